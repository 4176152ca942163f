//! Where a run's data goes: live events to the tokio side (status, subscribers), records to the
//! recorder thread. Both sends are non-blocking, so the control task never waits for either.

use serde_json::Value;
use shaker_drivers::{AccelBlock, Frame};

use super::types::{ControlUpdate, Event};

/// One item for the run's MCAP file.
#[derive(Debug, Clone)]
pub enum RecItem {
    Control(ControlUpdate),
    /// A raw accelerometer block; `full_scale_g` (the channel's clipping level, if known) helps
    /// find the ADC's step.
    Accel {
        block: AccelBlock,
        full_scale_g: Option<f64>,
    },
    /// A new instrument clock starts (at 0): the run's time base continues from the last time
    /// logged.
    ClockEpoch,
    /// Protocol and service events (steps, pauses, safety actions), as published.
    Event(Event),
    Trial {
        trial: usize,
        record: Value,
    },
    /// A request to the daemon during the run, accepted or refused.
    Audit(super::types::AuditEntry),
    Frame(Frame),
    /// A phase measurement (gas region: area, perimeter, moving fraction), at `t_s`.
    Phase {
        t_s: f64,
        value: Value,
    },
    ScanResult(Value),
    /// The simulated layer as spheres.
    Scene {
        t_s: f64,
        bead_diameter_m: f64,
        positions_m: Vec<[f64; 3]>,
        moving: Vec<bool>,
    },
}

/// Messages to the recorder thread.
#[derive(Debug)]
pub enum RecMsg {
    /// Create the attempt's file; the answer comes back on `done` (a run whose file cannot be
    /// created does not start). `previous`: the run's earlier attempts' files (its time base
    /// continues after them).
    Open {
        path: std::path::PathBuf,
        provenance: std::collections::BTreeMap<String, String>,
        previous: Vec<std::path::PathBuf>,
        done: std::sync::mpsc::Sender<Result<(), String>>,
    },
    Item(RecItem),
    Close {
        end: std::collections::BTreeMap<String, String>,
        done: Option<std::sync::mpsc::Sender<Result<(), String>>>,
    },
    /// Finish the open file (if any) and stop the thread.
    Shutdown,
}

/// The run's outlet, cloned into the guard and the protocol context.
#[derive(Debug, Clone)]
pub struct Sink {
    uid: String,
    hub: tokio::sync::mpsc::UnboundedSender<Event>,
    rec: std::sync::mpsc::Sender<RecMsg>,
}

impl Sink {
    pub fn new(
        uid: String,
        hub: tokio::sync::mpsc::UnboundedSender<Event>,
        rec: std::sync::mpsc::Sender<RecMsg>,
    ) -> Self {
        Self { uid, hub, rec }
    }
    pub fn uid(&self) -> &str {
        &self.uid
    }
    /// Publishes an event and records it.
    pub fn event(&self, e: Event) {
        let _ = self.rec.send(RecMsg::Item(RecItem::Event(e.clone())));
        let _ = self.hub.send(e);
    }
    /// Publishes an event without recording it.
    pub fn publish(&self, e: Event) {
        let _ = self.hub.send(e);
    }
    pub fn control(&self, update: ControlUpdate) {
        let _ = self.rec.send(RecMsg::Item(RecItem::Control(update)));
        let _ = self.hub.send(Event::Control {
            uid: self.uid.clone(),
            update,
        });
    }
    pub fn record(&self, item: RecItem) {
        let _ = self.rec.send(RecMsg::Item(item));
    }
    pub fn recorder(&self) -> &std::sync::mpsc::Sender<RecMsg> {
        &self.rec
    }
}
