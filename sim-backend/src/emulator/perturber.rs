//! The emulated serial perturber (protocol in `shaker_drivers::serial::perturber`).

use super::bench::{Bench, Instrument, Interface, KickRecord};

/// The perturber's command interpreter.
#[derive(Debug, Default)]
pub struct PerturberEmulator {
    count: u64,
}

/// Plate radius the relay board accepts, cm.
const MAX_RADIUS_CM: f64 = 6.0;

impl Instrument for PerturberEmulator {
    fn name(&self) -> &'static str {
        "perturber"
    }
    fn terminator(&self) -> &'static [u8] {
        b"\n"
    }
    fn handle(&mut self, line: &str, b: &mut Bench, _iface: Interface) -> Vec<String> {
        let (name, arg) = match line.split_once(' ') {
            Some((n, a)) => (n.to_ascii_uppercase(), a.trim()),
            None => (line.to_ascii_uppercase(), ""),
        };
        let reply = match name.as_str() {
            "ID?" => "ShakerLab,PERTURBER,0042,1.3".to_string(),
            "STAT?" if b.perturber_interlock => "FAULT interlock open".to_string(),
            "STAT?" => "READY".to_string(),
            "CNT?" | "RST" => format!("OK {}", self.count),
            "KICK" => {
                let v: Vec<Option<f64>> = arg
                    .split(',')
                    .map(|s| s.trim().parse::<f64>().ok().filter(|v| v.is_finite()))
                    .collect();
                match v.as_slice() {
                    [Some(x), Some(y), Some(s)] => {
                        if b.perturber_interlock {
                            "ERR 3 interlock open".to_string()
                        } else if x.hypot(*y) > MAX_RADIUS_CM || !(0.0..=2.0).contains(s) {
                            "ERR 2 out of range".to_string()
                        } else {
                            b.sync();
                            self.count += 1;
                            let t_s = b.plant_mut().time_s();
                            b.kicks.push(KickRecord {
                                t_s,
                                x_cm: *x,
                                y_cm: *y,
                                speed_m_per_s: *s,
                            });
                            format!("OK {}", self.count)
                        }
                    }
                    _ => "ERR 1 syntax".to_string(),
                }
            }
            _ => "ERR 1 syntax".to_string(),
        };
        vec![reply]
    }
}
