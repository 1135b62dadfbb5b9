//! The simulated analog front end: true motion → QA2000 → analog chain, stepped at a
//! fixed internal rate. Both simulated DASes sample it; time is the step count.

use super::analog::{AnalogChain, AnalogParams, AnalogSample, Input};
use super::motion::MotionSource;
use super::{Qa2000, Qa2000Params};
use crate::dsp::ParamError;
use crate::units::G_IN_S2;

pub struct FrontEnd {
    motion: Box<dyn MotionSource>,
    sensor: Qa2000,
    chain: AnalogChain,
    step_s: f64,
    start_s: f64,
    k: u64,
    last: AnalogSample,
}

impl FrontEnd {
    pub fn new(
        motion: Box<dyn MotionSource>,
        sensor: Qa2000Params,
        analog: AnalogParams,
        step_s: f64,
        seed: u64,
    ) -> Result<Self, ParamError> {
        Self::starting_at(motion, sensor, analog, step_s, seed, 0.0)
    }

    /// A front end whose first output is at `start_s` on the motion's clock.
    pub fn starting_at(
        motion: Box<dyn MotionSource>,
        sensor: Qa2000Params,
        analog: AnalogParams,
        step_s: f64,
        seed: u64,
        start_s: f64,
    ) -> Result<Self, ParamError> {
        let mut fe = Self {
            motion,
            sensor: Qa2000::new(sensor, step_s, seed)?,
            chain: AnalogChain::new(analog, step_s)?,
            step_s,
            start_s,
            k: 0,
            last: AnalogSample {
                volts: 0.0,
                clipped: false,
            },
        };
        // Start settled on the first input, as a system powered up for a while is.
        // The sensor's own bandwidth too: unsettled, a constant acceleration read as a
        // 1 kHz step at start (0.08 in of position lost after 1 s at 0.5 G).
        let a0 = fe.motion.accel_in_s2(start_s) / G_IN_S2;
        fe.sensor.settle(a0, 0.0);
        let i0 = fe.sensor.step(a0, 0.0);
        fe.chain.settle(i0);
        fe.last = fe.chain.step(i0);
        Ok(fe)
    }

    pub fn step_s(&self) -> f64 {
        self.step_s
    }

    /// Time of the current output.
    pub fn time_s(&self) -> f64 {
        self.start_s + self.k as f64 * self.step_s
    }

    /// The converter's input now.
    pub fn output(&self) -> AnalogSample {
        self.last
    }

    /// Advances one step and returns the new output.
    #[inline]
    pub fn step(&mut self) -> AnalogSample {
        self.k += 1;
        // The sensor's own clock (temperature, drift) runs from its power-up.
        let t = self.k as f64 * self.step_s;
        let a_g = self.motion.accel_in_s2(self.start_s + t) / G_IN_S2;
        let i = self.sensor.step(a_g, t);
        self.last = self.chain.step(i);
        self.last
    }

    /// Switches SW2; the output follows at once (the external input bypasses the
    /// filters, and the accelerometer's filter state is where it was).
    pub fn set_input(&mut self, input: Input) {
        self.chain.set_input(input);
        self.last = self.chain.output();
    }

    pub fn input(&self) -> Input {
        self.chain.input()
    }

    pub fn sensor(&self) -> &Qa2000 {
        &self.sensor
    }

    pub fn analog(&self) -> &AnalogChain {
        &self.chain
    }

    pub fn analog_mut(&mut self) -> &mut AnalogChain {
        &mut self.chain
    }
}
