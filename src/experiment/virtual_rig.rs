//! The virtual-time lab as a [`Rig`]: every step of a scheme is samples through the
//! same DAS, engine and table driver as the live lab, on one thread.

use super::scheme::{OnSample, Rig, RigError, Window};
use crate::engine::{BiasTime, Compensation, EngineCommand, Event};
use crate::lab::virtual_lab::{LabError, VirtualLab};
use crate::table::protocol::parse_commands;

pub struct VirtualRig {
    lab: VirtualLab,
    zupt_samples: u32,
    next_id: u64,
    window_samples: u64,
}

fn failed(e: LabError) -> RigError {
    RigError::Failed(e.to_string())
}

impl VirtualRig {
    pub fn new(lab: VirtualLab, zupt_samples: u32) -> Self {
        Self {
            lab,
            zupt_samples: zupt_samples.max(1),
            next_id: 1,
            window_samples: 0,
        }
    }

    pub fn lab(&mut self) -> &mut VirtualLab {
        &mut self.lab
    }

    fn id(&mut self) -> u64 {
        self.next_id += 1;
        self.next_id
    }
}

impl Rig for VirtualRig {
    fn rate_hz(&self) -> f64 {
        self.lab.das_info().rate_hz
    }

    fn zupt_samples(&self) -> u32 {
        self.zupt_samples
    }

    fn command_table(&mut self, text: &str) -> Result<(), RigError> {
        let cmds = parse_commands(text)
            .map_err(|e| RigError::Failed(format!("table command {text:?}: {e}")))?;
        self.lab
            .table()
            .send(&cmds)
            .map_err(|e| RigError::Failed(format!("table: {e}")))
    }

    fn wait_samples(&mut self, n: u64) -> Result<(), RigError> {
        self.lab.run(n, |_| {}).map(|_| ()).map_err(failed)
    }

    fn self_calibrate(&mut self) -> Result<(), RigError> {
        let das = self.lab.das_mut();
        das.stop()
            .and_then(|_| das.start())
            .map_err(|e| RigError::Failed(format!("SCAL: {e}")))
    }

    fn read_position_in(&mut self) -> Result<f64, RigError> {
        self.lab
            .table()
            .position_in()
            .map_err(|e| RigError::Failed(format!("table: {e}")))
    }

    fn zupt(&mut self, samples: u32) -> Result<f64, RigError> {
        let id = self.id();
        self.lab.engine_command(EngineCommand::Zupt { id, samples });
        // The window plus slack: a ZUPT that never ends is a defect, not a wait.
        for _ in 0..(samples as u64 + 16) {
            let e = self.lab.step().map_err(failed)?;
            if let Some(Event::ZuptDone {
                id: got, bias_g, ..
            }) = e.event
            {
                if got == id {
                    return Ok(bias_g);
                }
            }
        }
        Err(RigError::Failed(format!(
            "the engine did not finish a {samples}-sample ZUPT"
        )))
    }

    fn start_window(&mut self, comp: Compensation, listing_time: bool) -> Result<(), RigError> {
        let id = self.id();
        self.lab
            .engine_command(EngineCommand::SetBiasTime(BiasTime::listing(listing_time)));
        self.lab
            .engine_command(EngineCommand::SetCompensation(comp));
        self.lab.engine_command(EngineCommand::Reset {
            id,
            position_in: 0.0,
        });
        self.window_samples = 0;
        Ok(())
    }

    fn integrate(
        &mut self,
        n: u64,
        commands: Option<&str>,
        on_sample: OnSample<'_>,
    ) -> Result<Window, RigError> {
        if let Some(c) = commands {
            self.command_table(c)?;
        }
        let rate = self.rate_hz();
        let mut last = self.lab.last();
        for _ in 0..n {
            last = self.lab.step().map_err(failed)?;
            self.window_samples += 1;
            on_sample(
                self.window_samples as f64 / rate,
                last.position_in,
                last.encoder_in,
            );
        }
        Ok(Window {
            position_in: last.position_in,
            velocity_in_s: last.velocity_in_s,
            samples: self.window_samples,
            elapsed_s: self.window_samples as f64 / rate,
            position_sigma_in: last.position_sigma_in,
        })
    }

    fn fix_position(&mut self, window_position_in: f64) -> Result<(), RigError> {
        let id = self.id();
        self.lab.engine_command(EngineCommand::PositionFix {
            id,
            position_in: window_position_in,
            sigma_in: super::scheme::ENCODER_SIGMA_IN,
        });
        Ok(())
    }
}
