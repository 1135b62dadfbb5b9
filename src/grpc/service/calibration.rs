//! `iar.v1.CalibrationService`: the accelerometer's and the ADC's calibration, the
//! integration method, the sampling rate, the configuration.

use crate::daemon::{CalibrationStep, invalid};
use crate::das::AdcPhase;
use crate::grpc::auth::{authorize, lease_of};
use crate::grpc::convert::*;
use crate::grpc::pb;
use crate::grpc::service::{Api, BoxStream};
use tonic::{Request, Response, Status};

/// The reference `CalibrateAdc`'s REFERENCE_APPLIED phase may apply (V): the
/// AD1170's ECAL accepts 4.5–5.5 V.
pub const ECAL_REFERENCE_V: (f64, f64) = (4.5, 5.5);

#[tonic::async_trait]
impl pb::calibration_service_server::CalibrationService for Api {
    type CalibrateAccelerometerStream = BoxStream<pb::CalibrationProgress>;

    async fn calibrate_accelerometer(
        &self,
        req: Request<pb::CalibrateAccelerometerRequest>,
    ) -> Result<Response<Self::CalibrateAccelerometerStream>, Status> {
        authorize(&self.0, &req)?;
        self.0.motion_permitted(lease_of(&req)?.as_deref(), false)?;
        let n = req.into_inner().zupt_samples;
        let core = self.0.clone();
        let (ptx, mut prx) = tokio::sync::mpsc::channel::<CalibrationStep>(16);
        let (tx, out) = tokio::sync::mpsc::channel(16);
        tokio::spawn(async move {
            let run = core.calibrate_accelerometer(n, &ptx);
            tokio::pin!(run);
            let result = loop {
                tokio::select! {
                    r = &mut run => break r,
                    Some(p) = prx.recv() => {
                        let _ = tx.send(Ok(progress(p))).await;
                    }
                    // The client went away: dropping the calibration stops the table.
                    _ = tx.closed() => return,
                }
            };
            while let Ok(p) = prx.try_recv() {
                let _ = tx.send(Ok(progress(p))).await;
            }
            if let Err(e) = result {
                let _ = tx.send(Err(Status::from(e))).await;
            }
        });
        Ok(Response::new(Box::pin(
            tokio_stream::wrappers::ReceiverStream::new(out),
        )))
    }

    async fn calibrate_adc(
        &self,
        req: Request<pb::CalibrateAdcRequest>,
    ) -> Result<Response<pb::CalibrateAdcResponse>, Status> {
        authorize(&self.0, &req)?;
        let r = req.into_inner();
        let phase = match pb::AdcPhase::try_from(r.phase) {
            Ok(pb::AdcPhase::ReferenceApplied) => AdcPhase::ReferenceApplied,
            Ok(pb::AdcPhase::Readback) => AdcPhase::Readback,
            _ => return Err(invalid("phase", r.phase, "REFERENCE_APPLIED or READBACK").into()),
        };
        let input = (r.input_v != 0.0).then_some(r.input_v);
        // ECAL takes a full-scale reference: the AD1170 refuses (CMD ERR, which named
        // nothing) an input outside 4.5–5.5 V.
        if let (AdcPhase::ReferenceApplied, Some(v)) = (phase, input) {
            if !(v.is_finite() && (ECAL_REFERENCE_V.0..=ECAL_REFERENCE_V.1).contains(&v)) {
                return Err(invalid(
                    "input_v",
                    v,
                    format!(
                        "the ECAL reference must be {} to {} V",
                        ECAL_REFERENCE_V.0, ECAL_REFERENCE_V.1
                    ),
                )
                .into());
            }
        }
        let rb = self.0.calibrate_adc(phase, input, r.save).await?;
        Ok(Response::new(pb::CalibrateAdcResponse {
            reading_a_v: rb.reading_a_v,
            reading_b_v: rb.reading_b_v,
            nv_writes: rb.nv_writes,
        }))
    }

    async fn get_calibration(
        &self,
        _: Request<pb::GetCalibrationRequest>,
    ) -> Result<Response<pb::Calibration>, Status> {
        Ok(Response::new(calibration(&self.0.calibration())))
    }

    async fn set_integration_method(
        &self,
        req: Request<pb::SetIntegrationMethodRequest>,
    ) -> Result<Response<pb::Calibration>, Status> {
        authorize(&self.0, &req)?;
        let p = self.0.set_method(&req.into_inner().method).await?;
        Ok(Response::new(calibration(&p)))
    }

    async fn set_sampling_rate(
        &self,
        req: Request<pb::SetSamplingRateRequest>,
    ) -> Result<Response<pb::SetSamplingRateResponse>, Status> {
        authorize(&self.0, &req)?;
        let actual_rate_hz = self.0.set_rate(req.into_inner().rate_hz).await?;
        Ok(Response::new(pb::SetSamplingRateResponse {
            actual_rate_hz,
        }))
    }

    async fn get_config(
        &self,
        _: Request<pb::GetConfigRequest>,
    ) -> Result<Response<pb::Config>, Status> {
        let c = &self.0.cfg;
        let info = self.0.das_info();
        Ok(Response::new(pb::Config {
            das_profile: info.profile,
            rate_hz: info.rate_hz,
            filter_hz: info.filter_hz,
            range_g: info.range_g,
            listen: c.server.listen.to_string(),
            simulated: self.0.simulated(),
            table_port: self.0.table_path(),
            zupt_samples: c.engine.zupt_samples,
            travel_min_in: c.table.limits.travel_min_in,
            travel_max_in: c.table.limits.travel_max_in,
            max_speed_in_s: c.table.limits.max_speed_in_s,
            max_accel_in_s2: c.table.limits.max_accel_in_s2,
            lease_ttl_s: c.safety.lease_ttl_s,
            watchdog_s: c.safety.watchdog_s,
            stall_s: c.stream.stall_s,
            engine_profile: c.engine.profile.name().into(),
            estimator: c.engine.estimator.name().into(),
            auto_zupt: c.engine.auto_zupt,
        }))
    }
}
