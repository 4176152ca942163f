//! The `shaker` program under the name `shaker-e2e`, for the end-to-end suites of this package:
//! Cargo hands a test the path of its own package's binaries only (`CARGO_BIN_EXE_shaker-e2e`),
//! and two packages of one workspace must not both build a binary named `shaker`. The command
//! names itself `shaker` (clap's `name`), so what it prints is the daemon's `shaker`'s.

fn main() -> std::process::ExitCode {
    shaker_daemon::cli::main()
}
