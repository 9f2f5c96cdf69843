//! The simulated drive: a plant integrated exactly (zero-order hold, dead
//! time included) at a fixed period, with the imperfections real axes have:
//! measurement noise, quantisation, actuator saturation, a load disturbance,
//! a gain error, all seeded and reproducible.

pub mod arm;
pub mod arm_drive;
pub mod can_peer;
pub mod pdo_od;
pub mod peer;

use crate::drive::{Drive, Health, Reading};
use crate::error::{DriverError, Result};
use fractune_tuning::Plant;
use fractune_tuning::rng::Rng;
use fractune_tuning::simulate::ZohPlant;

/// Imperfections of the simulated axis.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SimOptions {
    /// Measurement noise standard deviation (output units).
    pub noise_sigma: f64,
    /// Measurement quantum (0: none), e.g. an encoder count.
    pub quantum: f64,
    /// Actuator limits (the plant never sees more).
    pub u_min: f64,
    /// Actuator limits.
    pub u_max: f64,
    /// Load disturbance added to the plant input from `disturbance_time` on.
    pub disturbance: f64,
    /// Time of the load disturbance step (s).
    pub disturbance_time: f64,
    /// Multiplies the plant gain (robustness runs).
    pub gain_scale: f64,
    /// Seed of the noise generator.
    pub seed: u64,
    /// A communication loss: [`SimulatedAxis::read`] delivers no fresh
    /// measurement then (the plant runs on).
    pub dropout: Option<Window>,
    /// A drive fault: [`SimulatedAxis::read`] flags it.
    pub fault: Option<Window>,
}

/// A stretch of simulated time, `[start_s, start_s + duration_s)`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Window {
    /// Its start (s since the simulation began).
    pub start_s: f64,
    /// Its length (s).
    pub duration_s: f64,
}

impl Window {
    /// Whether `t` lies in it.
    pub fn contains(&self, t: f64) -> bool {
        t >= self.start_s && t < self.start_s + self.duration_s
    }
}

impl Default for SimOptions {
    fn default() -> Self {
        SimOptions {
            noise_sigma: 0.0,
            quantum: 0.0,
            u_min: f64::NEG_INFINITY,
            u_max: f64::INFINITY,
            disturbance: 0.0,
            disturbance_time: f64::INFINITY,
            gain_scale: 1.0,
            seed: 1,
            dropout: None,
            fault: None,
        }
    }
}

/// A simulated axis: `measure()` the output, `apply(u)` for one period.
#[derive(Debug, Clone)]
pub struct SimulatedAxis {
    plant: ZohPlant,
    options: SimOptions,
    rng: Rng,
    t: f64,
    ts: f64,
    last_u: f64,
    last_reading: f64,
}

impl SimulatedAxis {
    /// An axis running `plant` at period `ts`.
    pub fn new(plant: &Plant, ts: f64, options: SimOptions) -> Result<Self> {
        if options.u_min >= options.u_max
            || options.u_min.is_nan()
            || options.u_max.is_nan()
            || !options.gain_scale.is_finite()
        {
            return Err(DriverError::Config {
                what: "simulated axis".into(),
                reason: format!(
                    "need u_min < u_max and a finite gain scale, got [{}, {}] and {}",
                    options.u_min, options.u_max, options.gain_scale
                ),
            });
        }
        let plant = ZohPlant::new(plant, ts).map_err(|e| DriverError::Config {
            what: "simulated plant".into(),
            reason: e.to_string(),
        })?;
        Ok(SimulatedAxis {
            plant,
            rng: Rng::new(options.seed),
            options,
            t: 0.0,
            ts,
            last_u: 0.0,
            last_reading: 0.0,
        })
    }

    /// Simulated time of the next measurement (s).
    pub fn time(&self) -> f64 {
        self.t
    }

    /// Sampling period (s).
    pub fn period(&self) -> f64 {
        self.ts
    }

    /// The noise-free plant output now.
    pub fn true_output(&self) -> f64 {
        self.plant.output()
    }

    /// The measured output now: true output, plus noise, quantised.
    pub fn measure(&mut self) -> f64 {
        let mut y = self.plant.output();
        if self.options.noise_sigma > 0.0 {
            y += self.options.noise_sigma * self.rng.normal();
        }
        if self.options.quantum > 0.0 {
            y = (y / self.options.quantum).round() * self.options.quantum;
        }
        y
    }

    /// The process image now: a fresh measurement, or during a configured
    /// dropout the last one delivered; the fault flag during a configured fault.
    pub fn read(&mut self) -> Reading {
        let t = self.t;
        let within = |w: Option<Window>| w.is_some_and(|w| w.contains(t));
        let fault = within(self.options.fault);
        if within(self.options.dropout) {
            return Reading {
                value: self.last_reading,
                fresh: false,
                fault,
            };
        }
        self.last_reading = self.measure();
        Reading {
            value: self.last_reading,
            fresh: true,
            fault,
        }
    }

    /// Applies `u` (saturated, disturbed, gain-scaled) for one period.
    pub fn apply(&mut self, u: f64) {
        let u = if u.is_finite() { u } else { self.last_u };
        let sat = u.clamp(self.options.u_min, self.options.u_max);
        self.last_u = sat;
        let load = if self.t >= self.options.disturbance_time {
            self.options.disturbance
        } else {
            0.0
        };
        self.plant.step(self.options.gain_scale * (sat + load));
        self.t += self.ts;
    }

    /// The last input the plant received (after saturation).
    pub fn applied(&self) -> f64 {
        self.last_u
    }
}

/// The simulator is stepped in place, on the loop thread: no I/O.
impl Drive for SimulatedAxis {
    fn read(&mut self) -> Reading {
        SimulatedAxis::read(self)
    }
    fn write(&mut self, u: f64) {
        self.apply(u);
    }
    fn hold(&mut self, periods: u64) {
        let u = self.applied();
        for _ in 0..periods {
            self.apply(u);
        }
    }
    fn health(&self) -> Health {
        Health {
            connected: true,
            samples: (self.time() / self.period()).round() as u64,
            ..Health::default()
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn saturation_gain_and_quantisation() {
        let p = Plant::fopdt(2.0, 0.5, 0.0).expect("plant");
        let opts = SimOptions {
            u_max: 1.0,
            gain_scale: 1.5,
            quantum: 0.01,
            ..SimOptions::default()
        };
        let mut axis = SimulatedAxis::new(&p, 0.01, opts).expect("axis");
        for _ in 0..2000 {
            axis.apply(10.0);
        }
        // Saturated at 1, gain 2 × 1.5.
        assert!((axis.true_output() - 3.0).abs() < 1e-9);
        let y = axis.measure();
        assert!((y / 0.01 - (y / 0.01).round()).abs() < 1e-9);
        assert_eq!(axis.applied(), 1.0);
    }

    #[test]
    fn load_disturbance_steps_in_at_its_time() {
        let p = Plant::fopdt(2.0, 0.1, 0.0).expect("plant");
        let opts = SimOptions {
            disturbance: 0.5,
            disturbance_time: 1.0,
            ..SimOptions::default()
        };
        let mut axis = SimulatedAxis::new(&p, 0.01, opts).expect("axis");
        for _ in 0..100 {
            axis.apply(0.0);
        }
        assert!(axis.true_output().abs() < 1e-12, "nothing before t = 1 s");
        for _ in 0..200 {
            axis.apply(0.0);
        }
        // 0.5 at the input through a gain of 2.
        assert!(
            (axis.true_output() - 1.0).abs() < 1e-6,
            "{}",
            axis.true_output()
        );
    }

    #[test]
    fn the_same_seed_gives_the_same_noise() {
        let p = Plant::fopdt(1.0, 1.0, 0.0).expect("plant");
        let opts = SimOptions {
            noise_sigma: 0.1,
            ..SimOptions::default()
        };
        let mut a = SimulatedAxis::new(&p, 0.01, opts).expect("axis");
        let mut b = SimulatedAxis::new(&p, 0.01, opts).expect("axis");
        let xa: Vec<f64> = (0..100).map(|_| a.measure()).collect();
        let xb: Vec<f64> = (0..100).map(|_| b.measure()).collect();
        assert_eq!(xa, xb);
        let var = xa.iter().map(|v| v * v).sum::<f64>() / 100.0;
        assert!((var.sqrt() - 0.1).abs() < 0.03, "{}", var.sqrt());
    }
}
