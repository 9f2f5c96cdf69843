//! Seeded global optimisation and the commensurate-order stability penalty
//! of the multilink-robot paper (eq. 30, Table 3).

pub mod commensurate;
pub mod coupled;

use crate::rng::Rng;
use serde::Serialize;

/// Settings of [`differential_evolution`].
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct DeSettings {
    /// Candidates per generation.
    pub population: usize,
    /// Generations.
    pub generations: usize,
    /// Differential weight F.
    pub weight: f64,
    /// Crossover probability CR.
    pub crossover: f64,
    /// Seed (runs are reproducible).
    pub seed: u64,
}

impl Default for DeSettings {
    fn default() -> Self {
        DeSettings {
            population: 24,
            generations: 60,
            weight: 0.6,
            crossover: 0.9,
            seed: 1,
        }
    }
}

/// Result of an optimisation.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Optimum {
    /// Best point.
    pub x: Vec<f64>,
    /// Its cost.
    pub cost: f64,
    /// Cost evaluations made.
    pub evaluations: usize,
    /// Best cost after each generation.
    pub history: Vec<f64>,
}

/// DE/rand/1/bin within the box `bounds` (`[lo, hi]` per coordinate),
/// minimising `cost`; non-finite costs count as +∞.
pub fn differential_evolution(
    bounds: &[[f64; 2]],
    settings: &DeSettings,
    mut cost: impl FnMut(&[f64]) -> f64,
) -> Optimum {
    let dim = bounds.len();
    let np = settings.population.max(4);
    let mut rng = Rng::new(settings.seed);
    let clean = |c: f64| if c.is_finite() { c } else { f64::INFINITY };
    let mut pop: Vec<Vec<f64>> = (0..np)
        .map(|_| {
            bounds
                .iter()
                .map(|b| b[0] + rng.uniform() * (b[1] - b[0]))
                .collect()
        })
        .collect();
    let mut costs: Vec<f64> = pop.iter().map(|x| clean(cost(x))).collect();
    let mut evaluations = np;
    let mut history = Vec::with_capacity(settings.generations);
    for _ in 0..settings.generations {
        for i in 0..np {
            let pick = |rng: &mut Rng, not: &[usize]| loop {
                let k = rng.below(np);
                if !not.contains(&k) {
                    break k;
                }
            };
            let a = pick(&mut rng, &[i]);
            let b = pick(&mut rng, &[i, a]);
            let c = pick(&mut rng, &[i, a, b]);
            let forced = rng.below(dim);
            let trial: Vec<f64> = (0..dim)
                .map(|j| {
                    if j == forced || rng.uniform() < settings.crossover {
                        let v = pop[a][j] + settings.weight * (pop[b][j] - pop[c][j]);
                        // Reflect back into the box.
                        let [lo, hi] = bounds[j];
                        if v < lo {
                            lo + (lo - v).min(hi - lo) * rng.uniform()
                        } else if v > hi {
                            hi - (v - hi).min(hi - lo) * rng.uniform()
                        } else {
                            v
                        }
                    } else {
                        pop[i][j]
                    }
                })
                .collect();
            let tc = clean(cost(&trial));
            evaluations += 1;
            if tc <= costs[i] {
                pop[i] = trial;
                costs[i] = tc;
            }
        }
        history.push(costs.iter().copied().fold(f64::INFINITY, f64::min));
    }
    let best = (0..np)
        .min_by(|&a, &b| costs[a].total_cmp(&costs[b]))
        .unwrap_or(0);
    Optimum {
        x: pop[best].clone(),
        cost: costs[best],
        evaluations,
        history,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn finds_the_rosenbrock_minimum_reproducibly() {
        let rosen = |x: &[f64]| (1.0 - x[0]).powi(2) + 100.0 * (x[1] - x[0] * x[0]).powi(2);
        let s = DeSettings {
            population: 30,
            generations: 300,
            ..DeSettings::default()
        };
        let a = differential_evolution(&[[-2.0, 2.0], [-1.0, 3.0]], &s, rosen);
        assert!(
            (a.x[0] - 1.0).abs() < 1e-3 && (a.x[1] - 1.0).abs() < 2e-3,
            "{:?}",
            a.x
        );
        let b = differential_evolution(&[[-2.0, 2.0], [-1.0, 3.0]], &s, rosen);
        assert_eq!(a, b, "same seed, same run");
        assert_eq!(a.evaluations, 30 + 30 * 300);
    }
}
