//! iarctl as the daemon's client: watch, status, zupt, set-position, calibrate,
//! set-rate, set-method, and the table through the daemon.

use super::Failure;
use clap::{Args, Subcommand};
use iar::grpc::pb;
use pb::calibration_service_client::CalibrationServiceClient;
use pb::position_service_client::PositionServiceClient;
use pb::system_service_client::SystemServiceClient;
use pb::table_service_client::TableServiceClient;
use std::io::Write;
use tonic::transport::{Certificate, Channel, ClientTlsConfig, Identity};

#[derive(Args, Clone)]
pub struct Conn {
    /// The daemon's address.
    #[arg(
        long,
        env = "IAR_ADDR",
        default_value = "http://127.0.0.1:50051",
        global = true
    )]
    pub addr: String,
    /// Operator bearer token (for motion and calibration RPCs).
    #[arg(long, env = "IAR_TOKEN", global = true)]
    pub token: Option<String>,
    /// With an https:// --addr: the CA certificate (PEM) that signed the daemon's.
    #[arg(long, env = "IAR_CA", value_name = "PEM", global = true)]
    pub ca: Option<std::path::PathBuf>,
    /// Client certificate (PEM) for mutual TLS; with --key.
    #[arg(
        long,
        env = "IAR_CERT",
        value_name = "PEM",
        global = true,
        requires = "key"
    )]
    pub cert: Option<std::path::PathBuf>,
    /// The client certificate's private key (PEM); with --cert.
    #[arg(
        long,
        env = "IAR_KEY",
        value_name = "PEM",
        global = true,
        requires = "cert"
    )]
    pub key: Option<std::path::PathBuf>,
}

impl Conn {
    /// The TLS settings an https:// address needs (none for http://).
    fn tls(&self) -> Result<Option<ClientTlsConfig>, Failure> {
        let read = |flag: &str, p: &std::path::Path| {
            std::fs::read(p).map_err(|e| {
                Failure::Usage(format!("invalid value '{}' for '{flag}': {e}", p.display()))
            })
        };
        if !self.addr.starts_with("https://") {
            if self.ca.is_some() || self.cert.is_some() {
                return Err(Failure::Usage(format!(
                    "--ca/--cert/--key need an https:// --addr (not '{}')",
                    self.addr
                )));
            }
            return Ok(None);
        }
        let Some(ca) = &self.ca else {
            return Err(Failure::Usage(
                "an https:// --addr needs --ca PEM: iarctl trusts no system roots".into(),
            ));
        };
        let mut t = ClientTlsConfig::new().ca_certificate(Certificate::from_pem(read("--ca", ca)?));
        if let (Some(c), Some(k)) = (&self.cert, &self.key) {
            t = t.identity(Identity::from_pem(read("--cert", c)?, read("--key", k)?));
        }
        Ok(Some(t))
    }
}

/// An error with its causes (tonic's transport errors say "transport error" alone).
fn chain(e: &dyn std::error::Error) -> String {
    let mut s = e.to_string();
    let mut src = e.source();
    while let Some(x) = src {
        s = format!("{s}: {x}");
        src = x.source();
    }
    s
}

#[derive(Subcommand, Clone)]
pub enum CalibrateCommand {
    /// The listing's calibrate_QA2000: A5., wait, ZUPT, standard move; SF from the encoder.
    Accel {
        #[arg(long, default_value = "0")]
        zupt_samples: u32,
    },
    /// ADC calibration, two phases: `reference` (+5 V applied → ECAL), then `readback`.
    Adc {
        #[arg(long, value_parser = ["reference", "readback"])]
        phase: String,
        /// Simulated lab: the voltage the lab applies (default 5 V / 2 V).
        #[arg(long, value_name = "V", allow_hyphen_values = true, value_parser = crate::cli::finite)]
        input: Option<f64>,
        /// With `readback`: save to the converters' non-volatile memory.
        #[arg(long)]
        save: bool,
    },
}

impl From<tonic::Status> for Failure {
    fn from(s: tonic::Status) -> Self {
        let mut msg = format!("{:?}: {}", s.code(), s.message());
        // A transport failure (a TLS alert, a reset) is in the causes.
        if let Some(src) = std::error::Error::source(&s) {
            msg = format!("{msg}: {}", chain(src));
        }
        if s.code() == tonic::Code::InvalidArgument {
            Failure::Usage(msg)
        } else {
            Failure::Other(anyhow::anyhow!(msg))
        }
    }
}

pub(crate) fn runtime() -> Result<tokio::runtime::Runtime, Failure> {
    // The connections run on a worker thread with SIGPIPE blocked: a daemon that
    // closes the socket (a TLS alert, a plain-text client on a TLS port) is then an
    // error, not a silent death, while the main thread keeps SIGPIPE's default for
    // `iarctl watch | head`.
    tokio::runtime::Builder::new_multi_thread()
        .worker_threads(1)
        .on_thread_start(|| {
            // SAFETY: sigset operations on a local set, then this thread's own mask.
            unsafe {
                let mut set: libc::sigset_t = std::mem::zeroed();
                libc::sigemptyset(&mut set);
                libc::sigaddset(&mut set, libc::SIGPIPE);
                libc::pthread_sigmask(libc::SIG_BLOCK, &set, std::ptr::null_mut());
            }
        })
        .enable_all()
        .build()
        .map_err(|e| Failure::Other(e.into()))
}

pub(crate) async fn connect(c: &Conn) -> Result<Channel, Failure> {
    let mut endpoint = Channel::from_shared(c.addr.clone())
        .map_err(|e| Failure::Usage(format!("invalid value '{}' for '--addr': {e}", c.addr)))?;
    if let Some(tls) = c.tls()? {
        endpoint = endpoint
            .tls_config(tls)
            .map_err(|e| Failure::Usage(format!("TLS settings: {}", chain(&e))))?;
    }
    endpoint
        .connect()
        .await
        .map_err(|e| Failure::Other(anyhow::anyhow!("{}: {}", c.addr, chain(&e))))
}

pub(crate) fn req<T>(c: &Conn, msg: T) -> Result<tonic::Request<T>, Failure> {
    let mut r = tonic::Request::new(msg);
    if let Some(t) = &c.token {
        let v = format!("Bearer {t}").parse().map_err(|_| {
            Failure::Usage("invalid value for '--token': not a header value".into())
        })?;
        r.metadata_mut().insert("authorization", v);
    }
    Ok(r)
}

fn state_name(s: i32) -> &'static str {
    match pb::MotionState::try_from(s) {
        Ok(pb::MotionState::AtRest) => "at rest",
        Ok(pb::MotionState::Moving) => "moving",
        Ok(pb::MotionState::ZuptInProgress) => "ZUPT",
        Ok(pb::MotionState::Fault) => "FAULT",
        Ok(pb::MotionState::Degraded) => "DEGRADED",
        _ => "?",
    }
}

/// Live position, updating in place. Pulled (SubscribePosition): one sample asked for
/// after each one shown, so what is shown is the newest however slow the terminal.
pub fn watch(c: Conn, rate_hz: f64, count: Option<u64>) -> Result<(), Failure> {
    runtime()?.block_on(async {
        let ch = connect(&c).await?;
        let (ask, demand) = tokio::sync::mpsc::channel(4);
        let options = pb::StreamPositionRequest { max_rate_hz: rate_hz, batch_size: 1, lag_policy: pb::LagPolicy::LatestOnly as i32 };
        let _ = ask.send(pb::PositionDemand { options: Some(options), batches: 1 }).await;
        let mut s = PositionServiceClient::new(ch)
            .subscribe_position(tokio_stream::wrappers::ReceiverStream::new(demand))
            .await?
            .into_inner();
        let (mut n, mut gaps) = (0u64, 0u64);
        let t0 = std::time::Instant::now();
        let mut out = std::io::stdout();
        while let Some(b) = s.message().await? {
            let _ = ask.send(pb::PositionDemand { options: None, batches: 1 }).await;
            gaps += b.gap_count;
            for x in b.samples {
                n += 1;
                let enc = x.encoder_in.map_or("   n/a   ".to_string(), |e| format!("{e:9.4}"));
                let err = x.encoder_in.map_or("   n/a  ".to_string(), |e| format!("{:+8.4}", x.position_in - e));
                let rate = n as f64 / t0.elapsed().as_secs_f64().max(1e-3);
                let _ = write!(
                    out,
                    "\rposition {:9.4} in  velocity {:+8.3} in/s  encoder {enc} in  error {err} in  {:>7}  {:5.1} Hz  gaps {gaps}   ",
                    x.position_in,
                    x.velocity_in_s,
                    state_name(x.state),
                    rate
                );
                let _ = out.flush();
                if count.is_some_and(|c| n >= c) {
                    println!();
                    return Ok(());
                }
            }
        }
        println!();
        Ok(())
    })
}

/// `iarctl status` of an arm daemon (`[lab] kind = "arm"`): its IMU loop, faults and
/// stops; the arm itself is `iarctl arm status`.
fn arm_status(s: &pb::SystemStatus) -> Result<(), Failure> {
    println!(
        "lab: arm (simulated; `iarctl arm status` for the arm), IMU {} at {:.1} Hz",
        s.das_profile, s.rate_hz
    );
    println!(
        "uptime_s: {:.1}  samples: {}  overruns: {}  lost_samples: {}  subscribers: {}",
        s.uptime_s, s.samples, s.overruns, s.lost_samples, s.subscribers
    );
    println!(
        "period error p50 ≤ {:.0}, p99 ≤ {:.0}, p99.9 ≤ {:.0}, max {:.0} µs  realtime priority: {}",
        s.period_error_p50_us,
        s.period_error_p99_us,
        s.period_error_p999_us,
        s.period_error_max_us,
        s.realtime_priority
    );
    println!(
        "stops: {} confirmed, {} unconfirmed; last {:?} in {:.3} s",
        s.stops_confirmed, s.stops_unconfirmed, s.last_stop_cause, s.last_stop_confirmed_s
    );
    for r in &s.fault_records {
        println!(
            "fault {}: {} ×{}{}",
            r.kind,
            r.cause,
            r.count,
            if r.latched { " (latched)" } else { "" }
        );
    }
    println!(
        "health: {}",
        if s.not_serving.is_empty() && s.motion_not_serving.is_empty() {
            "SERVING".to_string()
        } else {
            format!("NOT_SERVING: {} {}", s.not_serving, s.motion_not_serving)
        }
    );
    Ok(())
}

pub fn status(c: Conn) -> Result<(), Failure> {
    runtime()?.block_on(async {
        let ch = connect(&c).await?;
        let s = SystemServiceClient::new(ch.clone())
            .get_status(pb::GetStatusRequest {})
            .await?
            .into_inner();
        if s.lab_kind == "arm" {
            return arm_status(&s);
        }
        let cal = CalibrationServiceClient::new(ch.clone())
            .get_calibration(pb::GetCalibrationRequest {})
            .await?
            .into_inner();
        let cfg = CalibrationServiceClient::new(ch)
            .get_config(pb::GetConfigRequest {})
            .await?
            .into_inner();
        println!(
            "das: {} at {:.3} Hz ({}), filter {} Hz, ±{} G",
            s.das_profile,
            s.rate_hz,
            if s.simulated {
                "simulated lab"
            } else {
                "hardware"
            },
            cfg.filter_hz,
            cfg.range_g
        );
        println!("table: {}", cfg.table_port);
        println!(
            "uptime_s: {:.1}  samples: {}  overruns: {}  lost_samples: {}  subscribers: {}",
            s.uptime_s, s.samples, s.overruns, s.lost_samples, s.subscribers
        );
        println!(
            "period error p50 ≤ {:.0}, p99 ≤ {:.0}, p99.9 ≤ {:.0}, max {:.0} µs  realtime priority: {}",
            s.period_error_p50_us,
            s.period_error_p99_us,
            s.period_error_p999_us,
            s.period_error_max_us,
            s.realtime_priority
        );
        println!(
            "DAS read p99 ≤ {:.0}, p99.9 ≤ {:.0}, max {:.0} µs  {}",
            s.das_read_p99_us,
            s.das_read_p999_us,
            s.das_read_max_us,
            if s.das_clock_locked {
                format!(
                    "reads on the card's counter (crystal {:+.2} ppm against the host's, {} latches refused)",
                    s.das_clock_ppm, s.das_latches_refused
                )
            } else {
                "reads on the host's clock".to_string()
            }
        );
        println!(
            "sample age at publish (sampling thread → subscribers) p50 ≤ {:.0}, p99 ≤ {:.0}, max {:.0} µs",
            s.publish_age_p50_us, s.publish_age_p99_us, s.publish_age_max_us
        );
        println!(
            "calibration: SF {:.6}  bias {:+.6} G  B1 {:+.3e} G/s  method {}",
            cal.scale_factor, cal.bias_g, cal.bias_rate_g_per_s, cal.integration_method
        );
        if !s.table_link_up {
            println!(
                "table link: DOWN ({} resynchronisations)",
                s.table_link_resyncs
            );
        }
        // What health says, and why (GetStatus gives the same answer's reasons).
        let why = |w: &str| {
            if w.is_empty() {
                "SERVING".to_string()
            } else {
                format!("NOT_SERVING ({w})")
            }
        };
        println!("health: position {}", why(&s.not_serving));
        println!("health: motion {}", why(&s.motion_not_serving));
        println!(
            "gaps: {} ({} samples, {} bridged){}",
            s.gaps_total,
            s.gap_samples_total,
            s.bridged_samples,
            s.gaps
                .last()
                .map(|g| format!(
                    ", newest at {:.3} s: {} samples, left {}",
                    g.sample_time_s,
                    g.samples,
                    pb::MotionState::try_from(g.state)
                        .map(|m| m.as_str_name())
                        .unwrap_or("?")
                ))
                .unwrap_or_default()
        );
        if !s.web_url.is_empty() {
            println!("web console: {} (open it in a browser)", s.web_url);
        }
        if !s.foxglove_url.is_empty() {
            println!("foxglove: {} (open it in Foxglove's app)", s.foxglove_url);
        }
        if s.recording_ended {
            println!("das: the replayed recording ended");
        }
        if !s.das_failure.is_empty() {
            println!("das failure: {}", s.das_failure);
        }
        if !s.faults.is_empty() {
            println!("faults: {}", s.faults.join(", "));
        }
        if !s.store_writable {
            println!(
                "stores: NOT WRITABLE{} ({})",
                if s.experiment_store_read_only {
                    ", experiment store read-only"
                } else {
                    ""
                },
                s.store_reason
            );
        }
        if s.experiment_sets_interrupted_at_start > 0 {
            println!(
                "experiment sets interrupted (left running by an earlier daemon): {}",
                s.experiment_sets_interrupted_at_start
            );
        }
        Ok(())
    })
}

pub fn zupt(c: Conn, samples: u32) -> Result<(), Failure> {
    runtime()?.block_on(async {
        let r = PositionServiceClient::new(connect(&c).await?)
            .zupt(req(&c, pb::ZuptRequest { samples })?)
            .await?
            .into_inner();
        println!(
            "bias_g: {}\nposition_correction_in: {}\nsamples: {}",
            r.bias_g, r.position_correction_in, r.samples
        );
        Ok(())
    })
}

pub fn set_position(c: Conn, position_in: f64) -> Result<(), Failure> {
    runtime()?.block_on(async {
        PositionServiceClient::new(connect(&c).await?)
            .set_position(req(&c, pb::SetPositionRequest { position_in })?)
            .await?;
        println!("position set to {position_in} in");
        Ok(())
    })
}

pub fn set_rate(c: Conn, rate_hz: f64) -> Result<(), Failure> {
    runtime()?.block_on(async {
        let r = CalibrationServiceClient::new(connect(&c).await?)
            .set_sampling_rate(req(&c, pb::SetSamplingRateRequest { rate_hz })?)
            .await?
            .into_inner();
        println!("actual_rate_hz: {}", r.actual_rate_hz);
        Ok(())
    })
}

pub fn set_method(c: Conn, method: String) -> Result<(), Failure> {
    runtime()?.block_on(async {
        let r = CalibrationServiceClient::new(connect(&c).await?)
            .set_integration_method(req(&c, pb::SetIntegrationMethodRequest { method })?)
            .await?
            .into_inner();
        println!("integration_method: {}", r.integration_method);
        Ok(())
    })
}

pub fn calibrate(c: Conn, cmd: CalibrateCommand) -> Result<(), Failure> {
    runtime()?.block_on(async {
        let mut cal = CalibrationServiceClient::new(connect(&c).await?);
        match cmd {
            CalibrateCommand::Accel { zupt_samples } => {
                let mut s = cal
                    .calibrate_accelerometer(req(
                        &c,
                        pb::CalibrateAccelerometerRequest { zupt_samples },
                    )?)
                    .await?
                    .into_inner();
                while let Some(p) = s.message().await? {
                    println!("[{:3.0}%] {}", p.fraction * 100.0, p.step);
                    if let Some(r) = p.result {
                        println!(
                            "encoder_distance_in: {:.6}\ncomputed_distance_in: {:.6}",
                            p.encoder_distance_in, p.computed_distance_in
                        );
                        println!("scale_factor: {}\nbias_g: {}", r.scale_factor, r.bias_g);
                    }
                }
            }
            CalibrateCommand::Adc { phase, input, save } => {
                let phase = if phase == "reference" {
                    pb::AdcPhase::ReferenceApplied
                } else {
                    pb::AdcPhase::Readback
                };
                let r = cal
                    .calibrate_adc(req(
                        &c,
                        pb::CalibrateAdcRequest {
                            phase: phase as i32,
                            input_v: input.unwrap_or(0.0),
                            save,
                        },
                    )?)
                    .await?
                    .into_inner();
                if phase == pb::AdcPhase::Readback {
                    println!(
                        "reading_a_v: {}\nreading_b_v: {}\nnv_writes: {}",
                        r.reading_a_v, r.reading_b_v, r.nv_writes
                    );
                } else {
                    println!("ECAL done");
                }
            }
        }
        Ok(())
    })
}

fn print_table(s: &pb::TableStatus) {
    println!(
        "encoder_in: {:.6}\nmode: {}\nready: {}  moving: {}  homed: {}{}",
        s.encoder_in,
        s.mode,
        s.ready,
        s.moving,
        s.homed,
        if s.faults.is_empty() {
            String::new()
        } else {
            format!("\nfaults: {}", s.faults.join(", "))
        }
    );
}

/// `iarctl table …` without `--port`: through the daemon.
pub fn table(c: Conn, cmd: &crate::cli::TableCommand) -> Result<(), Failure> {
    use crate::cli::TableCommand as T;
    runtime()?.block_on(async {
        let mut t = TableServiceClient::new(connect(&c).await?);
        let s = match cmd {
            T::Position | T::Status => t
                .get_table_status(pb::GetTableStatusRequest {})
                .await?
                .into_inner(),
            T::Setup | T::Home => t
                .home(req(&c, pb::HomeRequest { no_wait: false })?)
                .await?
                .into_inner(),
            T::MoveAbs { position_in } => t
                .move_absolute(req(
                    &c,
                    pb::MoveAbsoluteRequest {
                        position_in: *position_in,
                        no_wait: false,
                    },
                )?)
                .await?
                .into_inner(),
            T::MoveInc { distance_in } => t
                .move_incremental(req(
                    &c,
                    pb::MoveIncrementalRequest {
                        distance_in: *distance_in,
                        no_wait: false,
                    },
                )?)
                .await?
                .into_inner(),
            T::Contour { frames } => t
                .contour(req(
                    &c,
                    pb::ContourRequest {
                        frames: frames.clone(),
                        no_wait: false,
                    },
                )?)
                .await?
                .into_inner(),
            T::StandardMove => {
                let before = t
                    .get_table_status(pb::GetTableStatusRequest {})
                    .await?
                    .into_inner()
                    .encoder_in;
                let start = std::time::Instant::now();
                let s = t
                    .contour(req(
                        &c,
                        pb::ContourRequest {
                            frames: iar::table::driver::STANDARD_MOVE.into(),
                            no_wait: false,
                        },
                    )?)
                    .await?
                    .into_inner();
                println!(
                    "distance_in: {:.6}\nduration_s: {:.3}",
                    s.encoder_in - before,
                    start.elapsed().as_secs_f64()
                );
                s
            }
            T::Abort => t.abort(req(&c, pb::AbortRequest {})?).await?.into_inner(),
            T::Raw { .. } => {
                return Err(Failure::Usage(
                    "'raw' talks to a controller directly: give '--port PATH|sim'".into(),
                ));
            }
        };
        print_table(&s);
        Ok(())
    })
}
