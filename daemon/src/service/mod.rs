//! The tokio service: run queue, control API, recording, journal and watchdog.
//!
//! Threads and tasks: the tokio runtime serves the API ([`api`]), keeps the queue and the live
//! status (the hub and the queue manager below) and handles signals. Runs execute on the control
//! thread ([`runner`]), never on the reactor, because instruments are blocking; everything the
//! control thread hands out (events, records) goes through non-blocking channels, so neither a
//! hammered API nor a busy recorder can delay a control update. The recorder ([`recorder`]) and
//! the watchdog ([`watchdog`]) have their own threads. State that must survive a crash is written
//! to the journal ([`journal`]) before it is acted on; each run's finished trials also go to its
//! trial journal ([`trials_file`]), from which an aborted scan resumes.
//!
//! Files: [`daemon`] starts the service and shuts it down, [`sockets`] and [`data_dir`] are what
//! it holds on the file system, [`shared`] is the state every task shares and the answer to each
//! request, [`queue`] edits and starts the queue, [`hub`] applies the control thread's events.
//! The service knows jobs only as [`job::Job`]s: [`job::JobCatalog`] (given by the command line)
//! parses protocol files; [`run_ctx::RunCtx`] is what a job sees; [`guard`] wraps every
//! instrument a run touches; [`safe_point`] is where pauses land. Who may ask for what is
//! [`auth`]'s (and the words of every refusal [`refusal`]'s); every way to e-stop, and the path
//! they share to the drive, is [`estop`]; the topics a run publishes, with their schemas, are
//! [`topics`], which the recorder and the live view both serve.

pub mod api;
pub mod api_types;
pub mod audit;
pub mod auth;
pub mod config;
pub mod daemon;
pub mod data_dir;
pub mod error;
pub mod estop;
pub mod guard;
pub mod hub;
pub mod job;
pub mod journal;
pub mod live_view;
pub mod queue;
pub mod recorder;
pub mod refusal;
pub mod run_ctx;
pub mod runner;
pub mod safe_point;
pub mod serial_config;
pub mod shared;
pub mod sink;
pub mod sockets;
pub mod topics;
pub mod trials_file;
pub mod types;
pub mod watchdog;
