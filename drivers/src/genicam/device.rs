//! The GenICam camera through Aravis (feature `genicam`).

use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

use aravis::prelude::*;
use aravis::{AcquisitionMode, Auto, Buffer, BufferStatus, PixelFormat, Stream};

use super::clock::FrameClock;
use super::config::{GenicamConfig, GenicamConfigError, check_scale};
use super::error::GenicamError;
use super::frame::{CameraInfo, GrabbedFrame};
use super::lighting::{Brightness, check_lighting};
use crate::camera::{Camera, Frame};

/// One open connection: the camera, its stream, and whether the camera still answers (a dead
/// camera is dropped without the stop command, which would only wait out its retries).
struct Link {
    cam: aravis::Camera,
    stream: Stream,
    control_lost: Arc<AtomicBool>,
    alive: bool,
}

impl Drop for Link {
    fn drop(&mut self) {
        if self.alive {
            let _ = self.cam.stop_acquisition();
        }
    }
}

/// A GigE Vision or USB3 Vision camera, acquiring continuously at the configured frame rate.
///
/// [`Camera::capture`] returns the next frame, stamped on the rig's clock ([`FrameClock`]) and
/// checked: Mono8, complete, lit (neither dark nor saturated) and with a plausible scale. A frame
/// that does not come within the frame timeout is [`GenicamError::Timeout`] if the camera still
/// answers a register read, [`GenicamError::Disconnected`] if it does not (unplugged, powered
/// off, its process killed); once disconnected, every capture says so until
/// [`GenicamCamera::reconnect`] succeeds.
pub struct GenicamCamera {
    cfg: GenicamConfig,
    link: Option<Link>,
    lost: Option<String>,
    clock: FrameClock,
    info: CameraInfo,
    timeout: Duration,
    last_frame_id: Option<u64>,
    missed_frames: u64,
}

fn reason(e: &aravis::glib::Error) -> String {
    e.message().to_string()
}

impl GenicamCamera {
    /// Opens and configures the camera and starts acquisition; frame times count from now.
    pub fn open(cfg: &GenicamConfig) -> Result<Self, GenicamError> {
        Self::open_with_clock(cfg, FrameClock::new(Instant::now()))
    }

    /// Opens the camera with frames stamped on `clock` (the rig passes its accelerometer's).
    pub fn open_with_clock(cfg: &GenicamConfig, clock: FrameClock) -> Result<Self, GenicamError> {
        cfg.validate()?;
        let (link, info) = connect(cfg)?;
        Ok(Self {
            cfg: cfg.clone(),
            link: Some(link),
            lost: None,
            clock,
            info,
            timeout: cfg.frame_timeout(),
            last_frame_id: None,
            missed_frames: 0,
        })
    }

    pub fn config(&self) -> &GenicamConfig {
        &self.cfg
    }

    /// What the camera reported when it was opened.
    pub fn info(&self) -> &CameraInfo {
        &self.info
    }

    /// Maps frame times onto another clock from now on.
    pub fn set_clock(&mut self, clock: FrameClock) {
        self.clock = clock;
    }

    /// Frames the camera numbered but that never arrived (gaps in the frame ids).
    pub fn missed_frames(&self) -> u64 {
        self.missed_frames
    }

    /// Why the camera is disconnected, if it is.
    pub fn lost(&self) -> Option<&str> {
        self.lost.as_deref()
    }

    /// Drops the connection and opens the camera again with the same settings.
    pub fn reconnect(&mut self) -> Result<(), GenicamError> {
        if let Some(mut old) = self.link.take() {
            old.alive = self.lost.is_none();
        }
        let (link, info) = connect(&self.cfg)?;
        self.link = Some(link);
        self.info = info;
        self.lost = None;
        self.last_frame_id = None;
        // A camera that restarted has restarted its clock too.
        self.clock.reset();
        Ok(())
    }

    fn disconnected(&mut self, why: String) -> GenicamError {
        if let Some(link) = self.link.as_mut() {
            link.alive = false;
        }
        self.lost = Some(why.clone());
        GenicamError::Disconnected {
            device: self.cfg.device.clone(),
            reason: why,
        }
    }

    /// The next frame, unchecked for lighting and scale (for focusing and calibrating).
    pub fn grab(&mut self) -> Result<GrabbedFrame, GenicamError> {
        let device = self.cfg.device.clone();
        if let Some(why) = &self.lost {
            return Err(GenicamError::Disconnected {
                device,
                reason: why.clone(),
            });
        }
        let Some(link) = self.link.as_ref() else {
            return Err(self.disconnected("not connected".into()));
        };
        if link.control_lost.load(Ordering::Relaxed) {
            return Err(self.disconnected(
                "control of the camera lost (another host took it, or it restarted)".into(),
            ));
        }
        let start = Instant::now();
        let popped = link
            .stream
            .timeout_pop_buffer(self.timeout.as_micros() as u64);
        let Some(buf) = popped else {
            let waited_s = start.elapsed().as_secs_f64();
            // A missed frame, or a camera that is gone: ask it something.
            return match link.cam.payload() {
                Ok(_) => Err(GenicamError::Timeout { device, waited_s }),
                Err(e) => Err(self.disconnected(format!(
                    "no frame within {waited_s:.2} s and no answer to a register read ({})",
                    reason(&e)
                ))),
            };
        };
        let arrived = Instant::now();
        let result = self.read_buffer(&buf, arrived);
        if let Some(link) = self.link.as_ref() {
            link.stream.push_buffer(buf);
        }
        result
    }

    fn read_buffer(
        &mut self,
        buf: &Buffer,
        arrived: Instant,
    ) -> Result<GrabbedFrame, GenicamError> {
        let device = self.cfg.device.clone();
        let frame_id = buf.frame_id();
        if let Some(prev) = self.last_frame_id {
            // GigE Vision 1.x frame ids are 16 bit and skip 0.
            let gap = if frame_id > prev {
                frame_id - prev
            } else {
                frame_id + 65_535 - prev
            };
            self.missed_frames += gap.saturating_sub(1).min(1_000);
        }
        self.last_frame_id = Some(frame_id);
        let status = buf.status();
        if status != BufferStatus::Success {
            return Err(GenicamError::Incomplete {
                device,
                frame_id,
                status: format!("{status:?}"),
            });
        }
        let format = buf.image_pixel_format();
        if format != PixelFormat::MONO_8 {
            return Err(GenicamError::FramePixelFormat {
                device,
                frame_id,
                got: format!("pixel format 0x{:08x}", format.raw()),
            });
        }
        let (w, h) = (
            buf.image_width().max(0) as u32,
            buf.image_height().max(0) as u32,
        );
        let need = w as usize * h as usize;
        let (ptr, len) = buf.data();
        if ptr.is_null() || len < need || need == 0 {
            return Err(GenicamError::Incomplete {
                device,
                frame_id,
                status: format!("{len} bytes for {w}×{h} Mono8"),
            });
        }
        // SAFETY: Aravis owns `len` readable bytes at `ptr` while `buf` is alive and not yet
        // pushed back to the stream, which happens only after this copy.
        let pixels = unsafe { std::slice::from_raw_parts(ptr, need) }.to_vec();
        let device_ns = buf.timestamp();
        let t_s = self.clock.stamp(device_ns, arrived);
        Ok(GrabbedFrame {
            t_s,
            width: w,
            height: h,
            pixels,
            frame_id,
            device_ns,
        })
    }
}

impl Camera for GenicamCamera {
    type Error = GenicamError;

    /// The next frame, checked for lighting and scale.
    fn capture(&mut self) -> Result<Frame, GenicamError> {
        let mm_per_px = self
            .cfg
            .mm_per_px
            .ok_or(GenicamError::Config(GenicamConfigError::Uncalibrated))?;
        let g = self.grab()?;
        check_scale(mm_per_px, self.cfg.plate_diameter_mm, g.width, g.height)?;
        let b = Brightness::of(&g.pixels);
        check_lighting(&b, &self.cfg.lighting)
            .map_err(|f| GenicamError::lighting(&self.cfg.device, g.t_s, f))?;
        let frame = Frame {
            t_s: g.t_s,
            width: g.width,
            height: g.height,
            mm_per_px,
            pixels: g.pixels,
        };
        frame
            .check_layout()
            .map_err(|source| GenicamError::Layout {
                device: self.cfg.device.clone(),
                source,
            })?;
        Ok(frame)
    }

    fn frame_rate_hz(&self) -> f64 {
        self.info.frame_rate_hz
    }
}

/// Opens the camera, applies the settings (each read back), and starts acquisition.
fn connect(cfg: &GenicamConfig) -> Result<(Link, CameraInfo), GenicamError> {
    let device = cfg.device.clone();
    let cam = aravis::Camera::new(Some(&cfg.device)).map_err(|e| GenicamError::Open {
        device: device.clone(),
        reason: reason(&e),
    })?;
    let setting = |feature: &'static str, value: String| {
        let device = device.clone();
        move |e: aravis::glib::Error| GenicamError::Setting {
            device,
            feature,
            value,
            reason: reason(&e),
        }
    };
    let formats = cam
        .dup_available_pixel_formats_as_strings()
        .map_err(setting("PixelFormat", "Mono8".into()))?;
    if !formats.iter().any(|f| f.as_str() == "Mono8") {
        return Err(GenicamError::NoMono8 {
            device,
            available: formats
                .iter()
                .map(|f| f.to_string())
                .collect::<Vec<_>>()
                .join(", "),
        });
    }
    cam.set_pixel_format(PixelFormat::MONO_8)
        .map_err(setting("PixelFormat", "Mono8".into()))?;
    let now = cam
        .pixel_format()
        .map_err(setting("PixelFormat", "Mono8".into()))?;
    if now != PixelFormat::MONO_8 {
        return Err(GenicamError::Setting {
            device,
            feature: "PixelFormat",
            value: "Mono8".into(),
            reason: format!("the camera kept 0x{:08x}", now.raw()),
        });
    }
    if let Some(r) = cfg.region {
        let value = format!("{}×{} at ({}, {})", r.width, r.height, r.x, r.y);
        cam.set_region(r.x as i32, r.y as i32, r.width as i32, r.height as i32)
            .map_err(setting("region", value.clone()))?;
        let got = cam.region().map_err(setting("region", value.clone()))?;
        if got != (r.x as i32, r.y as i32, r.width as i32, r.height as i32) {
            let inc = (
                cam.width_increment().unwrap_or(1),
                cam.height_increment().unwrap_or(1),
            );
            return Err(GenicamError::Setting {
                device,
                feature: "region",
                value,
                reason: format!(
                    "the camera set {}×{} at ({}, {}) (width/height steps {}/{} px, sensor {:?})",
                    got.2,
                    got.3,
                    got.0,
                    got.1,
                    inc.0,
                    inc.1,
                    cam.sensor_size().ok()
                ),
            });
        }
    }
    if let Some(e) = cfg.exposure_us {
        if cam.is_exposure_auto_available().unwrap_or(false) {
            cam.set_exposure_time_auto(Auto::Off)
                .map_err(setting("ExposureAuto", "Off".into()))?;
        }
        cam.set_exposure_time(e)
            .map_err(setting("ExposureTime", format!("{e} µs")))?;
        check_close(&device, "ExposureTime", e, cam.exposure_time().ok(), "µs")?;
    }
    if let Some(g) = cfg.gain {
        if cam.is_gain_auto_available().unwrap_or(false) {
            cam.set_gain_auto(Auto::Off)
                .map_err(setting("GainAuto", "Off".into()))?;
        }
        cam.set_gain(g).map_err(setting("Gain", format!("{g}")))?;
        check_close(&device, "Gain", g, cam.gain().ok(), "")?;
    }
    cam.set_acquisition_mode(AcquisitionMode::Continuous)
        .map_err(setting("AcquisitionMode", "Continuous".into()))?;
    let fps = cfg.frame_rate_hz;
    cam.set_frame_rate(fps)
        .map_err(setting("AcquisitionFrameRate", format!("{fps} frames/s")))?;
    let frame_rate_hz = cam
        .frame_rate()
        .map_err(setting("AcquisitionFrameRate", format!("{fps} frames/s")))?;
    check_close(
        &device,
        "AcquisitionFrameRate",
        fps,
        Some(frame_rate_hz),
        "frames/s",
    )?;
    let (x, y, width, height) = cam.region().map_err(setting("region", "read".into()))?;
    if let Some(s) = cfg.mm_per_px {
        check_scale(s, cfg.plate_diameter_mm, width as u32, height as u32)?;
    }
    let payload = cam
        .payload()
        .map_err(setting("PayloadSize", "read".into()))? as usize;
    let stream = cam.create_stream().map_err(|e| GenicamError::Open {
        device: device.clone(),
        reason: format!("cannot create the stream: {}", reason(&e)),
    })?;
    for _ in 0..cfg.n_buffers {
        stream.push_buffer(Buffer::new_allocate(payload));
    }
    let control_lost = Arc::new(AtomicBool::new(false));
    if let Some(dev) = cam.device() {
        let flag = Arc::clone(&control_lost);
        dev.connect_control_lost(move |_| flag.store(true, Ordering::Relaxed));
    }
    cam.start_acquisition()
        .map_err(setting("AcquisitionStart", "execute".into()))?;
    let text = |r: Result<aravis::glib::GString, aravis::glib::Error>| {
        r.map(|s| s.to_string()).unwrap_or_default()
    };
    let info = CameraInfo {
        vendor: text(cam.vendor_name()),
        model: text(cam.model_name()),
        serial: text(cam.device_serial_number()),
        region: (x as u32, y as u32, width as u32, height as u32),
        frame_rate_hz,
        exposure_us: cam.exposure_time().ok(),
        gain: cam.gain().ok(),
    };
    Ok((
        Link {
            cam,
            stream,
            control_lost,
            alive: true,
        },
        info,
    ))
}

/// A setting the camera accepted but rounded by more than 1 % is refused: the run would not
/// be the one configured.
fn check_close(
    device: &str,
    feature: &'static str,
    want: f64,
    got: Option<f64>,
    unit: &str,
) -> Result<(), GenicamError> {
    match got {
        Some(g) if (g - want).abs() <= 0.01 * want.abs().max(1e-9) => Ok(()),
        _ => Err(GenicamError::Setting {
            device: device.into(),
            feature,
            value: format!("{want} {unit}").trim().to_string(),
            reason: match got {
                Some(g) => format!("the camera runs at {g} {unit}").trim().to_string(),
                None => "cannot be read back".into(),
            },
        }),
    }
}
