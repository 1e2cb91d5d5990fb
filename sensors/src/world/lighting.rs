//! Lights and Lambert shading, and how the light of a room changes from run to run.
//!
//! Change runs are recorded on other days at other times: lamps dimmed or off, a warmer or
//! colder tint, sunlight from another angle. The change filter must not mistake a darker
//! picture of the same mug for a new mug, so every change run gets its own lighting.
//! Shadows are optional ([`super::shadow`]): under the field light model each lamp's
//! contribution is scaled by its shadow map's lit fraction; otherwise every surface facing a
//! lamp is lit by it.

use serde::{Deserialize, Serialize};

use super::config::RunSpec;
use super::geometry::{V3, normalize};
use super::shadow::ShadowMaps;
use crate::rng::{self, SplitMix64};

/// One light source.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "snake_case")]
pub enum Light {
    /// A lamp at a point, falling off softly with distance: `k / (k + d²)`.
    Point {
        /// Position in the world, metres.
        position_m: [f32; 3],
        /// Colour (linear, ~1 = white).
        colour: [f32; 3],
        /// Brightness factor (0 = off).
        intensity: f32,
        /// The `k` of the falloff, square metres.
        falloff_m2: f32,
    },
    /// Distant light (sun through a window).
    Directional {
        /// Unit vector pointing towards the light.
        towards: [f32; 3],
        /// Colour.
        colour: [f32; 3],
        /// Brightness factor.
        intensity: f32,
    },
}

/// The lighting of one run.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Lighting {
    /// Light reaching every surface regardless of orientation.
    pub ambient: [f32; 3],
    /// The sources.
    pub lights: Vec<Light>,
    /// Human-readable account of how this run's light differs from the baseline's.
    pub summary: String,
}

/// A light flattened for the shading loop.
#[derive(Debug, Clone, Copy)]
struct Flat {
    point: bool,
    v: V3,
    colour: V3,
    falloff: f32,
}

/// Shading-ready form of a [`Lighting`].
#[derive(Debug, Clone)]
pub struct Shader {
    ambient: V3,
    lights: Vec<Flat>,
    shadows: Option<ShadowMaps>,
}

impl Shader {
    /// The lamps (point lights that are on) as `(index, position)`; the index is the one
    /// [`Shader::set_shadows`]' maps are read with.
    pub fn point_lights(&self) -> Vec<(usize, V3)> {
        self.lights.iter().enumerate().filter(|(_, l)| l.point).map(|(k, l)| (k, l.v)).collect()
    }

    /// Number of lights that are on.
    pub fn light_count(&self) -> usize {
        self.lights.len()
    }

    /// Shadow maps to consult, indexed like the lights (`None`: no shadows).
    pub fn set_shadows(&mut self, shadows: Option<ShadowMaps>) {
        self.shadows = shadows;
    }

    /// Whether shadows are cast.
    pub fn has_shadows(&self) -> bool {
        self.shadows.is_some()
    }

    /// Lit fraction of `p` (normal `n`) for light `k` (1 without shadows).
    pub fn visibility(&self, k: usize, p: V3, n: V3) -> f32 {
        self.shadows.as_ref().map_or(1.0, |m| m.visibility(k, p, n))
    }

    /// Irradiance at point `p` with unit normal `n`: ambient plus Lambert's cosine law, each
    /// lamp scaled by its shadow map's lit fraction when shadows are set.
    #[inline]
    pub fn irradiance(&self, p: V3, n: V3) -> V3 {
        let mut e = self.ambient;
        for (k, l) in self.lights.iter().enumerate() {
            let (cos, atten) = if l.point {
                let d = l.v - p;
                let d2 = d.dot(d);
                let inv = 1.0 / d2.sqrt();
                (n.dot(d) * inv, l.falloff / (l.falloff + d2))
            } else {
                (n.dot(l.v), 1.0)
            };
            if cos > 0.0 {
                let lit = match &self.shadows {
                    Some(maps) if l.point => maps.visibility(k, p, n),
                    _ => 1.0,
                };
                if lit <= 0.0 {
                    continue;
                }
                let k = cos * atten * lit;
                // Spelled out: `e += l.colour * k` (the same sums) cost the caster's pixel loop
                // (`Renderer::band`, where this is inlined) ~9% more instructions: spills.
                e = V3::new(e.x + k * l.colour.x, e.y + k * l.colour.y, e.z + k * l.colour.z);
            }
        }
        e
    }
}

impl Lighting {
    /// The shading-ready form (lights that are off are dropped).
    pub fn shader(&self) -> Shader {
        let lights = self
            .lights
            .iter()
            .filter_map(|l| match *l {
                Light::Point { position_m, colour, intensity, falloff_m2 } => {
                    (intensity > 0.0).then(|| Flat {
                        point: true,
                        v: V3::from(position_m),
                        colour: V3::from(colour) * intensity,
                        falloff: falloff_m2,
                    })
                }
                Light::Directional { towards, colour, intensity } => (intensity > 0.0).then(|| Flat {
                    point: false,
                    v: normalize(V3::from(towards)),
                    colour: V3::from(colour) * intensity,
                    falloff: 0.0,
                }),
            })
            .collect();
        Shader { ambient: V3::from(self.ambient), lights, shadows: None }
    }

    /// The lighting of `run` in a room lit by ceiling lamps at `lamps` and, when
    /// `window_towards` is given, by daylight through a window in that direction.
    pub fn for_run(lamps: &[V3], window_towards: Option<V3>, seed: u64, run: RunSpec) -> Self {
        let neutral = [1.0, 0.97, 0.92];
        let mut lights: Vec<Light> = lamps
            .iter()
            .map(|&p| Light::Point {
                position_m: p.to_array(),
                colour: neutral,
                intensity: 0.75,
                falloff_m2: 6.0,
            })
            .collect();
        let mut ambient = [0.33, 0.33, 0.34];
        if let Some(w) = window_towards {
            lights.push(Light::Directional {
                towards: normalize(w).to_array(),
                colour: [0.95, 0.97, 1.0],
                intensity: 0.25,
            });
        }
        let RunSpec::Change(n) = run else {
            return Self { ambient, lights, summary: "baseline lighting".into() };
        };
        let mut r = SplitMix64::new(rng::hash(&[seed, 0x11647, u64::from(n)]));
        let mut uniform = |lo: f64, hi: f64| (lo + (hi - lo) * r.next_f64()) as f32;
        let dim = uniform(0.7, 1.25);
        let tint = uniform(-1.0, 1.0);
        let colour = [1.0 + 0.12 * tint, 0.97, 0.92 - 0.14 * tint];
        ambient = ambient.map(|a| a * dim);
        let off = if lamps.len() > 1 && uniform(0.0, 1.0) < 0.4 {
            Some((uniform(0.0, lamps.len() as f64) as usize).min(lamps.len() - 1))
        } else {
            None
        };
        let mut sun = String::new();
        for (k, l) in lights.iter_mut().enumerate() {
            match l {
                Light::Point { colour: c, intensity, .. } => {
                    *c = colour;
                    *intensity = if off == Some(k) { 0.0 } else { 0.75 * dim * uniform(0.8, 1.2) };
                }
                Light::Directional { towards, intensity, .. } => {
                    // Another time of day: the sun turns and changes strength.
                    let a = uniform(-0.6, 0.6);
                    let (s, c) = a.sin_cos();
                    *towards = normalize(V3::new(
                        c * towards[0] - s * towards[1],
                        s * towards[0] + c * towards[1],
                        towards[2],
                    ))
                    .to_array();
                    *intensity = uniform(0.0, 0.5);
                    sun = format!(", daylight {:.2}", *intensity);
                }
            }
        }
        let summary = format!(
            "brightness x{dim:.2}, tint {}{:.2}{}{sun}",
            if tint >= 0.0 { "warm " } else { "cold " },
            tint.abs(),
            off.map(|k| format!(", lamp {k} off")).unwrap_or_default()
        );
        Self { ambient, lights, summary }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn lambert_and_run_variation() {
        let lamps = [V3::new(1.0, 1.0, 2.5), V3::new(3.0, 1.0, 2.5)];
        let window = Some(V3::new(1.0, 0.0, 0.5));
        let base = Lighting::for_run(&lamps, window, 1, RunSpec::Baseline);
        let s = base.shader();
        // A floor point under a lamp is lit more than one facing away.
        let floor = V3::new(1.0, 1.0, 0.0);
        let up = s.irradiance(floor, V3::Z);
        let down = s.irradiance(floor, V3::NEG_Z);
        assert!(up.x > down.x + 0.3, "{up:?} {down:?}");
        assert_eq!(down.to_array(), base.ambient);
        let c1 = Lighting::for_run(&lamps, window, 1, RunSpec::Change(1));
        let c2 = Lighting::for_run(&lamps, window, 1, RunSpec::Change(2));
        assert_ne!(c1, base);
        assert_ne!(c1, c2);
        assert_eq!(c1, Lighting::for_run(&lamps, window, 1, RunSpec::Change(1)));
        assert!(c1.summary.contains("brightness"));
    }
}
