use std::process::ExitCode;

fn main() -> ExitCode {
    shaker_daemon::cli::main()
}
