//! [`LinearForecaster`]: the core's straight-line hand forecast
//! ([`LinearExtrapolation`]) behind the live loop's [`Forecaster`] trait.

use super::seams::Forecaster;
use std::time::Instant;
use teleop_core::forecast::{HandPredictor, LinearExtrapolation, Pose};

/// Straight-line extrapolation of the hand position from its filtered velocity, the
/// orientation held, fed with each new pose at its arrival time. A pose seen again (the
/// tracker slower than the loop) is not observed twice; after a gap longer than
/// `restart_after` (s) the velocity estimate starts afresh rather than bridging the gap.
pub struct LinearForecaster {
    predictor: LinearExtrapolation,
    origin: Instant,
    last: Option<(Pose, Instant)>,
    /// Longest gap between poses (s) over which the velocity estimate is kept.
    pub restart_after: f64,
}

impl LinearForecaster {
    /// The core's default predictor (velocity filter 50 ms, speed clip 3 m/s), restarting
    /// after gaps over 0.25 s.
    pub fn new() -> Self {
        Self {
            predictor: LinearExtrapolation::default(),
            origin: Instant::now(),
            last: None,
            restart_after: 0.25,
        }
    }
}

impl Default for LinearForecaster {
    fn default() -> Self {
        Self::new()
    }
}

impl Forecaster for LinearForecaster {
    fn forecast(&mut self, latest: &Pose, at: Instant, ts: f64, out: &mut [Pose]) {
        let seen = self.last.is_some_and(|(p, t)| p == *latest && t == at);
        if !seen {
            if let Some((_, t)) = self.last {
                if at.saturating_duration_since(t).as_secs_f64() > self.restart_after {
                    self.predictor = LinearExtrapolation::default();
                }
            }
            let t = at.saturating_duration_since(self.origin).as_secs_f64();
            self.predictor.observe(t, latest);
            self.last = Some((*latest, at));
        }
        out.fill(*latest);
        self.predictor.forecast(ts, out);
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::time::Duration;
    use teleop_core::kinematics::Quat;
    use teleop_core::types::Vec3;

    fn pose(x: f64) -> Pose {
        Pose::new(Vec3::new(x, 0.2, 0.3), Quat::new(0.0, 0.6, 0.8, 0.0))
    }

    #[test]
    fn a_steady_hand_motion_is_extrapolated_along_its_line() {
        let mut f = LinearForecaster::new();
        let t0 = Instant::now();
        let mut out = [pose(0.0); 10];
        // 0.5 m/s along x, a pose every 10 ms for 1 s; asked twice per pose (dedup).
        for k in 0..=100 {
            let at = t0 + Duration::from_millis(10 * k);
            f.forecast(&pose(0.005 * k as f64), at, 0.1, &mut out);
            f.forecast(&pose(0.005 * k as f64), at, 0.1, &mut out);
        }
        assert_eq!(out.len(), 10);
        for (k, p) in out.iter().enumerate() {
            let expect = 0.5 + 0.5 * 0.1 * (k + 1) as f64;
            assert!(
                (p.position[0] - expect).abs() < 1e-3,
                "node {k}: {} vs {expect}",
                p.position[0]
            );
            assert_eq!(p.orientation, pose(0.0).orientation);
        }
    }

    #[test]
    fn a_gap_restarts_the_velocity_estimate() {
        let mut f = LinearForecaster::new();
        let t0 = Instant::now();
        let mut out = [pose(0.0); 3];
        f.forecast(&pose(0.0), t0, 0.1, &mut out);
        // The hand reappears 0.5 m away after 1 s of silence: no 0.5 m/s phantom motion.
        f.forecast(&pose(0.5), t0 + Duration::from_secs(1), 0.1, &mut out);
        assert!(
            out.iter().all(|p| (p.position[0] - 0.5).abs() < 1e-12),
            "{out:?}"
        );
    }
}
