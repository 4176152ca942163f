//! The jobs the daemon runs, one module each: [`hold`] (hold Γ set points), [`steps`] (a step
//! list on the instrument rig), [`scan`] (a hysteresis scan file; [`scan_progress`] how far it
//! is), [`front`] (a front-velocity file, on the instruments), [`script`] (a protocol script,
//! `.rhai`); [`slurm`] runs a scan's trials as Slurm jobs (`shaker scan --executor
//! slurm`). [`parse`] tells them apart by the file's type; [`catalog`] hands the
//! parser to the service, which sees jobs only as [`Job`]s.

pub mod errors;
pub mod front;
pub mod hold;
pub mod scan;
pub mod scan_progress;
pub mod script;
pub mod slurm;
pub mod steps;

use serde::Deserialize;

use self::errors::toml_error;
use crate::service::job::{Job, JobCatalog};

/// Parses a protocol file's text into its job: a script by its file name (`.rhai`), a TOML file
/// by its top-level keys (`[hold]`, `[steps]`, `frequencies_hz` for a scan, `points` for a
/// front-velocity file). Errors name the file, the line and the field.
pub fn parse(text: &str, path: Option<&str>) -> Result<Box<dyn Job>, String> {
    let name = path.unwrap_or("<submitted>");
    if script::is_script(path) {
        return script::ScriptProtocol::parse(text, name).map(|p| Box::new(p) as Box<dyn Job>);
    }
    let table: toml::Table = text.parse().map_err(|e| toml_error(name, text, &e))?;
    if table.contains_key("hold") {
        return hold::HoldProtocol::parse(text, name).map(|p| Box::new(p) as Box<dyn Job>);
    }
    if table.contains_key("steps") {
        #[derive(Deserialize)]
        #[serde(deny_unknown_fields)]
        struct StepsFile {
            steps: steps::StepsProtocol,
        }
        let f: StepsFile = toml::from_str(text).map_err(|e| toml_error(name, text, &e))?;
        return Ok(Box::new(f.steps));
    }
    if table.contains_key("frequencies_hz") {
        return scan::ScanProtocol::parse(text, name).map(|p| Box::new(p) as Box<dyn Job>);
    }
    if table.contains_key("points") {
        return front::FrontProtocol::parse(text, name).map(|p| Box::new(p) as Box<dyn Job>);
    }
    Err(format!(
        "{name}: unknown protocol: expected a scan file (`frequencies_hz`, ...), a front-velocity \
         file (`points`, ...), a [hold] or a [steps] table, or a script (.rhai) (keys found: {})",
        table.keys().cloned().collect::<Vec<_>>().join(", ")
    ))
}

/// What the service is started with: this parser, and the rigs' drive-off at start.
pub fn catalog() -> JobCatalog {
    JobCatalog {
        parse,
        drive_off: crate::rig::switch_drive_off,
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::service::config::SafetyConfig;

    #[test]
    fn hold_files_parse_and_errors_name_line_and_field() {
        let p = parse(
            "[hold]\nfreq_hz = 80.0\ngamma_g = [0.5, 0.9]\nhold_s = 1.0\n",
            Some("h.toml"),
        )
        .unwrap();
        assert_eq!((p.kind(), p.total_trials()), ("hold", Some(2)));
        let e = parse(
            "[hold]\nfreq_hz = 80.0\ngamma_g = [0.5]\nhold_s = 1.0\nhodl = 2\n",
            Some("h.toml"),
        )
        .unwrap_err();
        assert!(e.contains("h.toml:5") && e.contains("hodl"), "{e}");
        let e = parse(
            "[hold]\nfreq_hz = 80.0\ngamma_g = [0.5, -1]\nhold_s = 1.0\n",
            Some("h.toml"),
        )
        .unwrap_err();
        assert!(e.contains("gamma_g[1]"), "{e}");
        // A file of none of the kinds: the error names the file and the keys it found.
        let e = parse("x = 1\nspeed = 2\n", None).unwrap_err();
        assert!(
            e.starts_with("<submitted>: unknown protocol: expected"),
            "{e}"
        );
        assert!(e.ends_with("(keys found: speed, x)"), "{e}");
        let p = parse(
            "[hold]\nfreq_hz = 80.0\ngamma_g = [0.5, 4.0]\nhold_s = 1.0\n",
            None,
        )
        .unwrap();
        let e = p.check_limits(&SafetyConfig::default()).unwrap_err();
        assert!(
            e.contains("gamma_g[1]") && e.contains("safe maximum"),
            "{e}"
        );
    }

    #[test]
    fn each_file_type_finds_its_job() {
        let steps = "[steps]\ntrials = 2\n[[steps.sequence]]\nstep = \"drive_off\"\n";
        assert_eq!(parse(steps, Some("s.toml")).unwrap().kind(), "steps");
        let scan = std::fs::read_to_string(concat!(
            env!("CARGO_MANIFEST_DIR"),
            "/../examples/smoke-sim.toml"
        ))
        .unwrap();
        let path = concat!(env!("CARGO_MANIFEST_DIR"), "/../examples/smoke-sim.toml");
        assert_eq!(parse(&scan, Some(path)).unwrap().kind(), "scan");
        let path = concat!(env!("CARGO_MANIFEST_DIR"), "/../examples/band_closing.rhai");
        let script = std::fs::read_to_string(path).unwrap();
        assert_eq!(parse(&script, Some(path)).unwrap().kind(), "script");
        let path = concat!(
            env!("CARGO_MANIFEST_DIR"),
            "/../examples/front-velocity.toml"
        );
        let front = std::fs::read_to_string(path).unwrap();
        let job = parse(&front, Some(path)).unwrap();
        assert_eq!((job.kind(), job.total_trials()), ("front", Some(2)));
    }
}
