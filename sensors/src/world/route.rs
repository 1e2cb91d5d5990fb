//! Route variants: which way a run goes round its site. A patrol never retraces its baseline
//! exactly — the robot drifts to another lane, an operator drives the loop the other way
//! round, a mission is flown faster with other stops, a person walks it with a phone — so a
//! change run compared against its baseline must not either, or every patrol keyframe has a
//! pixel-aligned twin and the change checks look better than they are.
//!
//! Spelled on command lines as the value of `route=` (`world:office:change1:route=offset`):
//!
//! | variant          | what it does                                                          |
//! |------------------|-----------------------------------------------------------------------|
//! | `baseline`       | the site's patrol route as it is                                      |
//! | `offset[:M]`     | every stop moved `M` metres sideways (0.2–0.8, default 0.4)            |
//! | `reversed`       | the same stops, visited in reverse order (leaving the first the other way) |
//! | `brisk`          | 1.35× faster, holds 60 % as long, looks taken from other stops        |
//! | `handheld`       | the baseline stops, the camera carried by a walking person            |
//!
//! **Offset.** Each stop moves `M` perpendicular to the direction of travel through it (the
//! bisector of the legs in and out): all to the left, all to the right, or each to whichever
//! side is free, whichever of the three keeps the route farthest from the baseline's. "Free"
//! means at least [`WALL_CLEARANCE_M`] from every wall and [`BODY_CLEARANCE_M`] from the floor
//! footprint of every piece of furniture and thing standing on the floor, at the stop and along
//! both legs (sampled every 2 cm). Where the room has no lane `M` away — the office corridor is
//! about 0.4 m wide for the robot's centre — the offset is clamped to the largest free fraction
//! of `M`, down to none; [`RouteStops::offsets_m`] says what each stop got. Look targets stay:
//! the robot turns to the same furniture from its new place.
//!
//! **Brisk.** The baseline's stops become pass-through waypoints; the looks are taken 35 % of
//! the way along the next leg. Every position lies on the baseline's own legs, so the route is
//! free wherever the baseline is.
//!
//! Change runs default to a variant other than the baseline's ([`Route::default_for`]): the
//! `n`-th change run goes `offset`, `reversed`, `brisk`, `offset`, ... for `n` = 1, 2, 3, 4, ...;
//! the baseline run defaults to `baseline`.

use std::fmt;
use std::str::FromStr;

use super::config::RunSpec;
use super::geometry::V3;
use super::site::Stop;

/// Default lateral offset of `route=offset`, millimetres.
pub const OFFSET_DEFAULT_MM: u32 = 400;
/// Smallest accepted lateral offset, millimetres.
pub const OFFSET_MIN_MM: u32 = 200;
/// Largest accepted lateral offset, millimetres.
pub const OFFSET_MAX_MM: u32 = 800;
/// Closest a route comes to a wall (camera centre), metres.
pub const WALL_CLEARANCE_M: f32 = 0.3;
/// Closest a route comes to the floor footprint of furniture or things on the floor, metres:
/// about the half-width of a small indoor robot or a walker, and just under the 0.22 m the
/// baseline routes keep.
pub const BODY_CLEARANCE_M: f32 = 0.2;
/// Speed and turn-rate factor of `route=brisk`.
pub const BRISK_PACE: f64 = 1.35;
/// Fraction of each hold kept by `route=brisk`.
pub const BRISK_HOLD: f64 = 0.6;
/// Where along the next leg `route=brisk` takes each look.
pub const BRISK_LOOK_AT: f32 = 0.35;

/// How a run goes round its site. See the module documentation.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum Route {
    /// The site's route as it is.
    Baseline,
    /// Every stop moved sideways by `mm` millimetres ([`OFFSET_MIN_MM`]..=[`OFFSET_MAX_MM`]).
    Offset {
        /// The lateral offset, millimetres.
        mm: u32,
    },
    /// The stops in reverse order.
    Reversed,
    /// Faster, shorter holds, looks taken elsewhere along the route.
    Brisk,
    /// The baseline stops, carried by hand (implies [`super::PathKind::Handheld`]).
    Handheld,
}

/// Why a route could not be parsed.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum RouteError {
    /// No such variant.
    #[error("unknown route {0:?}; available: baseline, offset[:METRES], reversed, brisk, handheld")]
    Unknown(String),
    /// The offset is not a number.
    #[error("route offset {0:?} is not a number of metres")]
    BadOffset(String),
    /// The offset is outside the accepted range.
    #[error("route offset {0} m is outside 0.2..=0.8 m")]
    OffsetOutOfRange(f64),
}

impl Route {
    /// The route a run takes when none is given: the baseline route for the baseline run;
    /// `offset` (0.4 m), `reversed`, `brisk` in turn for change runs 1, 2, 3, 4, ...
    pub fn default_for(run: RunSpec) -> Route {
        match run {
            RunSpec::Baseline => Route::Baseline,
            RunSpec::Change(n) => match n.saturating_sub(1) % 3 {
                0 => Route::Offset { mm: OFFSET_DEFAULT_MM },
                1 => Route::Reversed,
                _ => Route::Brisk,
            },
        }
    }

    /// The lateral offset, metres (0 for the other variants).
    pub fn offset_m(self) -> f64 {
        match self {
            Route::Offset { mm } => f64::from(mm) / 1000.0,
            _ => 0.0,
        }
    }

    /// Checks the offset's range (a parsed route always passes; a built one may not).
    pub fn validate(self) -> Result<(), RouteError> {
        match self {
            Route::Offset { mm } if !(OFFSET_MIN_MM..=OFFSET_MAX_MM).contains(&mm) => {
                Err(RouteError::OffsetOutOfRange(f64::from(mm) / 1000.0))
            }
            _ => Ok(()),
        }
    }
}

impl fmt::Display for Route {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Route::Baseline => f.write_str("baseline"),
            Route::Offset { mm } if *mm == OFFSET_DEFAULT_MM => f.write_str("offset"),
            // Millimetres as metres without trailing zeros: 450 -> 0.45.
            Route::Offset { mm } => {
                let frac = format!("{:03}", mm % 1000);
                write!(f, "offset:{}.{}", mm / 1000, frac.trim_end_matches('0'))
            }
            Route::Reversed => f.write_str("reversed"),
            Route::Brisk => f.write_str("brisk"),
            Route::Handheld => f.write_str("handheld"),
        }
    }
}

impl FromStr for Route {
    type Err = RouteError;

    fn from_str(s: &str) -> Result<Self, Self::Err> {
        match s {
            "baseline" => Ok(Route::Baseline),
            "offset" => Ok(Route::Offset { mm: OFFSET_DEFAULT_MM }),
            "reversed" => Ok(Route::Reversed),
            "brisk" => Ok(Route::Brisk),
            "handheld" => Ok(Route::Handheld),
            _ => {
                let Some(v) = s.strip_prefix("offset:") else {
                    return Err(RouteError::Unknown(s.to_owned()));
                };
                let m: f64 =
                    v.trim_end_matches('m').parse().map_err(|_| RouteError::BadOffset(v.to_owned()))?;
                if !m.is_finite() || !(0.2 - 1e-9..=0.8 + 1e-9).contains(&m) {
                    return Err(RouteError::OffsetOutOfRange(m));
                }
                Ok(Route::Offset { mm: (m * 1000.0).round() as u32 })
            }
        }
    }
}

/// Where a route may go: the room and the floor footprints of what stands on the floor.
#[derive(Debug, Clone)]
pub struct Floor {
    /// Room size x, y, metres.
    pub room: [f32; 2],
    /// Axis-aligned floor footprints `(min, max)`, world metres.
    pub obstacles: Vec<([f32; 2], [f32; 2])>,
}

impl Floor {
    /// The floor of a room of size `room` with `obstacles`.
    pub fn new(room: V3, obstacles: Vec<([f32; 2], [f32; 2])>) -> Self {
        Self { room: [room.x, room.y], obstacles }
    }

    /// Distance from `p` to the nearest footprint (infinite with none), metres.
    pub fn body_clearance(&self, p: [f32; 2]) -> f32 {
        self.obstacles
            .iter()
            .map(|(lo, hi)| {
                let dx = (lo[0] - p[0]).max(p[0] - hi[0]).max(0.0);
                let dy = (lo[1] - p[1]).max(p[1] - hi[1]).max(0.0);
                dx.hypot(dy)
            })
            .fold(f32::INFINITY, f32::min)
    }

    /// Whether the carrier may stand at `p`.
    pub fn free(&self, p: [f32; 2]) -> bool {
        let w = WALL_CLEARANCE_M;
        p[0] >= w
            && p[1] >= w
            && p[0] <= self.room[0] - w
            && p[1] <= self.room[1] - w
            && self.body_clearance(p) >= BODY_CLEARANCE_M
    }

    /// Whether the straight leg `a → b` is free (sampled every 2 cm, ends included).
    pub fn free_leg(&self, a: [f32; 2], b: [f32; 2]) -> bool {
        let n = (((b[0] - a[0]).hypot(b[1] - a[1]) / 0.02).ceil() as usize).max(1);
        (0..=n).all(|k| {
            let t = k as f32 / n as f32;
            self.free([a[0] + t * (b[0] - a[0]), a[1] + t * (b[1] - a[1])])
        })
    }
}

/// The stops of a route and how fast it is driven.
#[derive(Debug, Clone, PartialEq)]
pub struct RouteStops {
    /// The stops, in order (a closed loop).
    pub stops: Vec<Stop>,
    /// Speed and turn-rate factor (1 = the carrier's usual pace).
    pub pace: f64,
    /// For `offset`: the lateral offset each stop got, metres (signed: + left of travel),
    /// parallel to `stops`; empty for the other variants.
    pub offsets_m: Vec<f32>,
}

fn unit(v: [f32; 2]) -> Option<[f32; 2]> {
    let n = v[0].hypot(v[1]);
    (n > 1e-6).then(|| [v[0] / n, v[1] / n])
}

/// The left normal of the direction of travel through stop `i` of the loop `stops`.
fn lateral(stops: &[Stop], i: usize) -> [f32; 2] {
    let n = stops.len();
    let (prev, at, next) = (stops[(i + n - 1) % n].at, stops[i].at, stops[(i + 1) % n].at);
    let u_in = unit([at[0] - prev[0], at[1] - prev[1]]).unwrap_or([1.0, 0.0]);
    let u_out = unit([next[0] - at[0], next[1] - at[1]]).unwrap_or(u_in);
    let t = unit([u_in[0] + u_out[0], u_in[1] + u_out[1]]).unwrap_or(u_out);
    [-t[1], t[0]]
}

/// The stops of `route` round the baseline `patrol` on `floor`.
pub fn stops_for(route: Route, patrol: &[Stop], floor: &Floor) -> RouteStops {
    let plain = |stops: Vec<Stop>, pace| RouteStops { stops, pace, offsets_m: Vec::new() };
    let n = patrol.len();
    if n < 2 {
        return plain(patrol.to_vec(), 1.0);
    }
    match route {
        Route::Baseline | Route::Handheld => plain(patrol.to_vec(), 1.0),
        Route::Reversed => {
            let mut stops = vec![patrol[0]];
            stops.extend(patrol[1..].iter().rev());
            plain(stops, 1.0)
        }
        Route::Brisk => {
            let mut stops = Vec::with_capacity(2 * n);
            for (i, s) in patrol.iter().enumerate() {
                let next = patrol[(i + 1) % n].at;
                let t = BRISK_LOOK_AT;
                let at = [s.at[0] + t * (next[0] - s.at[0]), s.at[1] + t * (next[1] - s.at[1])];
                let hold = ((f64::from(s.hold) * BRISK_HOLD).round() as u32).max(u32::from(s.hold > 0));
                stops.push(Stop { at: s.at, look: None, hold: 0 });
                stops.push(Stop { at, look: s.look, hold });
            }
            plain(stops, BRISK_PACE)
        }
        Route::Offset { mm } => offset(patrol, floor, mm as f32 / 1000.0),
    }
}

/// Steps of the clamped offset: fractions k / STEPS of the set distance.
const STEPS: u32 = 20;

fn offset(patrol: &[Stop], floor: &Floor, d: f32) -> RouteStops {
    let n = patrol.len();
    let normals: Vec<[f32; 2]> = (0..n).map(|i| lateral(patrol, i)).collect();
    let place = |i: usize, off: f32| {
        let (a, l) = (patrol[i].at, normals[i]);
        [a[0] + off * l[0], a[1] + off * l[1]]
    };
    let fractions = |side: f32| (1..=STEPS).rev().map(move |k| side * d * k as f32 / STEPS as f32);
    // Per stop: the largest free fraction of d on the preferred side (`None`: either side,
    // left on a tie), else on the other; 0 keeps the baseline stop.
    let plan = |prefer: Option<f32>| -> Vec<f32> {
        let mut offs: Vec<f32> = (0..n)
            .map(|i| {
                let mut tries: Vec<f32> = match prefer {
                    Some(side) => fractions(side).chain(fractions(-side)).collect(),
                    None => fractions(1.0).zip(fractions(-1.0)).flat_map(|(l, r)| [l, r]).collect(),
                };
                tries.push(0.0);
                tries.into_iter().find(|&m| m == 0.0 || floor.free(place(i, m))).unwrap_or(0.0)
            })
            .collect();
        // Then the legs: while one is blocked, pull its ends back towards the baseline a step
        // at a time. Bounded: every pass shrinks some offset, and zero offsets give the
        // baseline's own legs.
        let step = d / STEPS as f32;
        for _ in 0..(STEPS as usize * n + 1) {
            let blocked = (0..n).find(|&i| {
                let j = (i + 1) % n;
                (offs[i] != 0.0 || offs[j] != 0.0) && !floor.free_leg(place(i, offs[i]), place(j, offs[j]))
            });
            let Some(i) = blocked else { break };
            for k in [i, (i + 1) % n] {
                let m = offs[k].abs() - step;
                offs[k] = if m <= 1e-6 { 0.0 } else { m.copysign(offs[k]) };
            }
        }
        offs
    };
    // A lane on one side reads best (no zig-zag across the baseline); take whichever plan
    // keeps the route farthest from the baseline's on average, left first on a tie.
    let total = |o: &Vec<f32>| o.iter().map(|m| m.abs()).sum::<f32>();
    let mut best = plan(Some(1.0));
    for other in [plan(Some(-1.0)), plan(None)] {
        if total(&other) > total(&best) + 1e-4 {
            best = other;
        }
    }
    let stops = (0..n).map(|i| Stop { at: place(i, best[i]), ..patrol[i] }).collect();
    RouteStops { stops, pace: 1.0, offsets_m: best }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn names_round_trip_and_bad_offsets_are_typed_errors() {
        for r in [
            Route::Baseline,
            Route::Offset { mm: 400 },
            Route::Offset { mm: 200 },
            Route::Offset { mm: 450 },
            Route::Offset { mm: 800 },
            Route::Offset { mm: 625 },
            Route::Reversed,
            Route::Brisk,
            Route::Handheld,
        ] {
            assert_eq!(r.to_string().parse::<Route>(), Ok(r), "{r}");
            assert!(r.validate().is_ok());
        }
        assert_eq!(Route::Offset { mm: 450 }.to_string(), "offset:0.45");
        assert_eq!("offset:0.6".parse::<Route>(), Ok(Route::Offset { mm: 600 }));
        assert_eq!("offset:0.4".parse::<Route>().map(|r| r.to_string()), Ok("offset".into()));
        assert_eq!("offset:5".parse::<Route>(), Err(RouteError::OffsetOutOfRange(5.0)));
        assert_eq!("offset:0.1".parse::<Route>(), Err(RouteError::OffsetOutOfRange(0.1)));
        assert!(matches!("offset:NaN".parse::<Route>(), Err(RouteError::OffsetOutOfRange(_))));
        assert!(matches!("offset:far".parse::<Route>(), Err(RouteError::BadOffset(_))));
        assert!(matches!("sideways".parse::<Route>(), Err(RouteError::Unknown(_))));
        assert!(Route::Offset { mm: 900 }.validate().is_err());
    }

    #[test]
    fn change_runs_default_to_another_route() {
        assert_eq!(Route::default_for(RunSpec::Baseline), Route::Baseline);
        let firsts: Vec<Route> = (1..=4).map(|n| Route::default_for(RunSpec::Change(n))).collect();
        assert_eq!(
            firsts,
            [
                Route::Offset { mm: OFFSET_DEFAULT_MM },
                Route::Reversed,
                Route::Brisk,
                Route::Offset { mm: 400 }
            ]
        );
    }

    use crate::world::trajectory::tests::square;

    #[test]
    fn offset_moves_stops_sideways_and_clamps_at_obstacles() {
        let open = Floor::new(V3::new(4.0, 4.0, 2.5), Vec::new());
        let r = stops_for(Route::Offset { mm: 500 }, &square(), &open);
        // A counter-clockwise square: left of travel is inwards, every corner 0.5 m along its
        // bisector normal.
        for (s, b) in r.stops.iter().zip(square()) {
            let d = (s.at[0] - b.at[0]).hypot(s.at[1] - b.at[1]);
            assert!((d - 0.5).abs() < 1e-5, "{s:?}");
            assert_eq!((s.look, s.hold), (b.look, b.hold));
            assert!((s.at[0] - 2.0).abs() < (b.at[0] - 2.0).abs(), "inwards: {s:?}");
        }
        assert!(r.offsets_m.iter().all(|m| (*m - 0.5).abs() < 1e-6));
        // A box inside the square blocks the inside lane: stops go outwards, or as far as free.
        let blocked = Floor::new(V3::new(4.0, 4.0, 2.5), vec![([1.2, 1.2], [2.8, 2.8])]);
        let r = stops_for(Route::Offset { mm: 500 }, &square(), &blocked);
        for (s, m) in r.stops.iter().zip(&r.offsets_m) {
            assert!(blocked.free(s.at), "{s:?}");
            assert!(m.abs() <= 0.5 + 1e-6);
        }
        for i in 0..4 {
            assert!(blocked.free_leg(r.stops[i].at, r.stops[(i + 1) % 4].at), "leg {i}");
        }
        // Nowhere to go at all: the baseline stops.
        let walls = Floor::new(V3::new(1.4, 1.4, 2.5), Vec::new());
        let tight = vec![
            Stop { at: [0.6, 0.6], look: None, hold: 0 },
            Stop { at: [0.8, 0.6], look: None, hold: 0 },
            Stop { at: [0.8, 0.8], look: None, hold: 0 },
        ];
        let r = stops_for(Route::Offset { mm: 800 }, &tight, &walls);
        assert!(r.stops.iter().all(|s| walls.free(s.at)));
    }

    #[test]
    fn reversed_and_brisk_stops() {
        let open = Floor::new(V3::new(4.0, 4.0, 2.5), Vec::new());
        let r = stops_for(Route::Reversed, &square(), &open);
        let at: Vec<[f32; 2]> = r.stops.iter().map(|s| s.at).collect();
        assert_eq!(at, [[1.0, 1.0], [1.0, 3.0], [3.0, 3.0], [3.0, 1.0]]);
        let b = stops_for(Route::Brisk, &square(), &open);
        assert_eq!((b.stops.len(), b.pace), (8, BRISK_PACE));
        assert_eq!(b.stops[1].look, Some([0.0, 0.0]));
        assert_eq!(b.stops[1].hold, 6);
        assert!((b.stops[1].at[0] - 1.7).abs() < 1e-6 && b.stops[1].at[1] == 1.0);
        assert_eq!(stops_for(Route::Handheld, &square(), &open).stops, square());
    }
}
