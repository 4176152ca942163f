//! The tokio service: run queue, control API, recording, journal and watchdog.
