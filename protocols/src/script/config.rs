//! What bounds a script (budgets) and the defaults its steps take.

use serde::{Deserialize, Serialize};

use super::dry_run::DryRunTiming;
use super::step::Limits;

/// Budgets that bound a script, in the dry run and the real run alike.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct Budget {
    /// Rhai operations (each statement, expression, call) per run.
    pub max_operations: u64,
    /// Steps (calls of step functions, `record` included) per run.
    pub max_steps: usize,
    /// Time on the backend's clock (virtual in the dry run) a script may take.
    pub max_time_s: f64,
    /// Wall time the whole check may take (a guard on expensive single operations).
    pub max_check_wall_s: f64,
    pub max_string_bytes: usize,
    /// Elements of an array, nested arrays counted.
    pub max_array_len: usize,
    pub max_map_len: usize,
    pub max_call_levels: usize,
    pub max_expr_depth: usize,
    pub max_variables: usize,
    pub max_functions: usize,
    pub max_log_lines: usize,
}

impl Default for Budget {
    fn default() -> Self {
        Budget {
            max_operations: 2_000_000,
            max_steps: 20_000,
            // Three days: a long weekend of scans.
            max_time_s: 3.0 * 86_400.0,
            max_check_wall_s: 10.0,
            max_string_bytes: 16 * 1024,
            max_array_len: 10_000,
            max_map_len: 1_000,
            max_call_levels: 32,
            max_expr_depth: 64,
            max_variables: 256,
            max_functions: 256,
            max_log_lines: 1_000,
        }
    }
}

/// What the short forms (`quench()`, `find_a_l(f)`, `perturb_at_cm(x, y)`) mean.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct Defaults {
    pub quench_s: f64,
    pub quench_g: f64,
    pub perturb_speed_m_per_s: f64,
    /// Γ range the searches explore.
    pub search_range_g: (f64, f64),
}

impl Default for Defaults {
    fn default() -> Self {
        Defaults {
            quench_s: 25.0,
            quench_g: 2.5,
            perturb_speed_m_per_s: 0.3,
            search_range_g: (0.5, 1.5),
        }
    }
}

/// Everything a script is checked and run with.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct ScriptConfig {
    pub limits: Limits,
    pub budget: Budget,
    pub defaults: Defaults,
    pub timing: DryRunTiming,
}
