//! Poses over time, and the rule that places an image on them.
//!
//! ```text
//! pose samples (t_k, p_k, yaw_k) sorted by t; an image stamped s with t_k <= s <= t_{k+1}:
//!   a   = (s - t_k) / (t_{k+1} - t_k)
//!   p   = p_k + a (p_{k+1} - p_k)
//!   yaw = wrap(yaw_k + a wrap(yaw_{k+1} - yaw_k))      (the shortest arc; wrap into [-pi, pi))
//! s = t_k exactly: sample k itself.
//! skipped: s < t_0 (before first), s > t_last (after last), t_{k+1} - t_k > max_pose_gap (gap).
//! yaw of a quaternion (x, y, z, w) = atan2(2 (w z + x y), 1 - 2 (y^2 + z^2)).
//! ```
//!
//! A TUM trajectory file has one sample a line, `t tx ty tz qx qy qz qw`, `#` comment lines;
//! an ASL (EuRoC, TUM-VI) CSV one a line, `t_ns, px, py, pz, qw, qx, qy, qz[, more columns]` (nanoseconds, and
//! the quaternion's w first), `#` header lines;
//! a KITTI pose file one row-major 3x4 matrix `[R | t]` a line, the pose of frame i.

use std::f64::consts::PI;
use std::path::Path;

use super::error::RobotError;

/// A rigid transform: translation and unit quaternion (x, y, z, w).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Pose {
    /// Translation in metres.
    pub translation: [f64; 3],
    /// Rotation as a quaternion `[x, y, z, w]`.
    pub rotation: [f64; 4],
}

impl Pose {
    /// The identity transform.
    pub const IDENTITY: Pose = Pose {
        translation: [0.0; 3],
        rotation: [0.0, 0.0, 0.0, 1.0],
    };

    /// `self * other`: first `other`, then `self` (parent→mid composed with mid→child gives parent→child).
    pub fn then(&self, other: &Pose) -> Pose {
        let r = rotate(self.rotation, other.translation);
        Pose {
            translation: [
                self.translation[0] + r[0],
                self.translation[1] + r[1],
                self.translation[2] + r[2],
            ],
            rotation: quat_mul(self.rotation, other.rotation),
        }
    }

    /// Rotation about z of the orientation, in radians.
    pub fn yaw(&self) -> f64 {
        let [x, y, z, w] = self.rotation;
        (2.0 * (w * z + x * y)).atan2(1.0 - 2.0 * (y * y + z * z))
    }

    /// Linear in translation, slerp in rotation, at fraction `a` from `self` to `other`.
    pub(crate) fn lerp(&self, other: &Pose, a: f64) -> Pose {
        let t = std::array::from_fn(|i| {
            self.translation[i] + a * (other.translation[i] - self.translation[i])
        });
        Pose {
            translation: t,
            rotation: slerp(self.rotation, other.rotation, a),
        }
    }
}

fn quat_mul(a: [f64; 4], b: [f64; 4]) -> [f64; 4] {
    let [ax, ay, az, aw] = a;
    let [bx, by, bz, bw] = b;
    [
        aw * bx + ax * bw + ay * bz - az * by,
        aw * by - ax * bz + ay * bw + az * bx,
        aw * bz + ax * by - ay * bx + az * bw,
        aw * bw - ax * bx - ay * by - az * bz,
    ]
}

fn rotate(q: [f64; 4], v: [f64; 3]) -> [f64; 3] {
    let p = quat_mul(
        quat_mul(q, [v[0], v[1], v[2], 0.0]),
        [-q[0], -q[1], -q[2], q[3]],
    );
    [p[0], p[1], p[2]]
}

fn slerp(a: [f64; 4], b: [f64; 4], t: f64) -> [f64; 4] {
    let mut dot: f64 = (0..4).map(|i| a[i] * b[i]).sum();
    let mut b = b;
    if dot < 0.0 {
        dot = -dot;
        b = b.map(|v| -v);
    }
    let (wa, wb) = if dot > 0.9995 {
        (1.0 - t, t)
    } else {
        let theta = dot.clamp(-1.0, 1.0).acos();
        let s = theta.sin();
        (((1.0 - t) * theta).sin() / s, (t * theta).sin() / s)
    };
    let q: [f64; 4] = std::array::from_fn(|i| wa * a[i] + wb * b[i]);
    let n = q.iter().map(|v| v * v).sum::<f64>().sqrt();
    if n > 0.0 {
        q.map(|v| v / n)
    } else {
        a
    }
}

/// An angle wrapped into `[-pi, pi)`.
pub fn wrap_angle(a: f64) -> f64 {
    (a + PI).rem_euclid(2.0 * PI) - PI
}

/// One pose sample: where the robot was at `stamp`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PoseSample {
    /// Seconds.
    pub stamp: f64,
    /// Position `[x, y, z]` in metres.
    pub position: [f64; 3],
    /// Rotation about z in radians.
    pub yaw: f64,
}

/// Why an image got no pose.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum SkipReason {
    /// Stamped before the first pose sample.
    BeforeFirst,
    /// Stamped after the last pose sample.
    AfterLast,
    /// The two samples around its stamp are more than `max_pose_gap` apart.
    Gap,
}

/// Pose samples sorted by stamp.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Trajectory {
    samples: Vec<PoseSample>,
}

impl Trajectory {
    /// A trajectory of the samples, sorted by stamp (stable: equal stamps keep their order).
    pub fn new(mut samples: Vec<PoseSample>) -> Self {
        samples.retain(|s| s.stamp.is_finite());
        samples.sort_by(|a, b| a.stamp.total_cmp(&b.stamp));
        Trajectory { samples }
    }

    /// The samples, by stamp.
    pub fn samples(&self) -> &[PoseSample] {
        &self.samples
    }

    /// The position and yaw at `stamp` (see the module docs), or why there is none.
    pub fn interpolate(
        &self,
        stamp: f64,
        max_pose_gap: f64,
    ) -> Result<([f64; 3], f64), SkipReason> {
        let (first, last) = match (self.samples.first(), self.samples.last()) {
            (Some(f), Some(l)) => (f, l),
            _ => return Err(SkipReason::BeforeFirst),
        };
        if stamp.is_nan() || stamp < first.stamp {
            return Err(SkipReason::BeforeFirst);
        }
        if stamp > last.stamp {
            return Err(SkipReason::AfterLast);
        }
        let j = self.samples.partition_point(|s| s.stamp <= stamp);
        if j == self.samples.len() {
            return Ok((last.position, last.yaw));
        }
        let (s0, s1) = (&self.samples[j - 1], &self.samples[j]);
        if s0.stamp == stamp {
            return Ok((s0.position, s0.yaw));
        }
        let dt = s1.stamp - s0.stamp;
        if dt > max_pose_gap {
            return Err(SkipReason::Gap);
        }
        let a = (stamp - s0.stamp) / dt;
        let p = std::array::from_fn(|i| s0.position[i] + a * (s1.position[i] - s0.position[i]));
        let yaw = wrap_angle(s0.yaw + a * wrap_angle(s1.yaw - s0.yaw));
        Ok((p, yaw))
    }
}

fn read_text(path: &Path) -> Result<String, RobotError> {
    let bytes = super::read_regular(path)?;
    String::from_utf8(bytes).map_err(|_| RobotError::bad_file(path, "not UTF-8 text"))
}

/// The lines of a text file that are neither blank nor `#` comments, with their numbers from 1.
pub(crate) fn data_lines(text: &str) -> impl Iterator<Item = (usize, &str)> {
    text.lines()
        .enumerate()
        .map(|(i, l)| (i + 1, l.trim()))
        .filter(|(_, l)| !l.is_empty() && !l.starts_with('#'))
}

pub(crate) fn parse_numbers<const N: usize>(
    path: &Path,
    line: usize,
    text: &str,
) -> Result<[f64; N], RobotError> {
    let bad = |what: String| RobotError::BadLine {
        path: path.to_path_buf(),
        line,
        what,
    };
    let fields: Vec<&str> = text.split_whitespace().collect();
    if fields.len() != N {
        return Err(bad(format!("expected {N} numbers, found {}", fields.len())));
    }
    let mut out = [0.0; N];
    for (o, f) in out.iter_mut().zip(&fields) {
        *o = f
            .parse::<f64>()
            .ok()
            .filter(|v| v.is_finite())
            .ok_or_else(|| bad(format!("{f:?} is not a number")))?;
    }
    Ok(out)
}

/// Reads a TUM trajectory file: `t tx ty tz qx qy qz qw` a line, `#` comments.
pub fn read_tum_trajectory(path: &Path) -> Result<Trajectory, RobotError> {
    tum_trajectory(path, &read_text(path)?)
}

fn tum_trajectory(path: &Path, text: &str) -> Result<Trajectory, RobotError> {
    let mut samples = Vec::new();
    for (line, l) in data_lines(text) {
        let [t, x, y, z, qx, qy, qz, qw] = parse_numbers::<8>(path, line, l)?;
        let pose = Pose {
            translation: [x, y, z],
            rotation: [qx, qy, qz, qw],
        };
        samples.push(PoseSample {
            stamp: t,
            position: [x, y, z],
            yaw: pose.yaw(),
        });
    }
    Ok(Trajectory::new(samples))
}

/// Seconds of a stamp in integer nanoseconds, its whole seconds and the rest added in f64 (as exact as f64
/// seconds can be).
pub fn ns_to_seconds(ns: u64) -> f64 {
    (ns / 1_000_000_000) as f64 + (ns % 1_000_000_000) as f64 * 1e-9
}

/// Reads a trajectory file of either text format, told from its first data line: an ASL CSV (commas) or a TUM
/// file (spaces).
pub fn read_trajectory(path: &Path) -> Result<Trajectory, RobotError> {
    let text = read_text(path)?;
    let is_csv = data_lines(&text)
        .next()
        .is_some_and(|(_, l)| l.contains(','));
    if is_csv {
        asl_trajectory(path, &text)
    } else {
        tum_trajectory(path, &text)
    }
}

/// Reads an ASL trajectory CSV (EuRoC's `state_groundtruth_estimate0/data.csv`, TUM-VI's `mocap0/data.csv`):
/// `t_ns, px, py, pz, qw, qx, qy, qz` and any further columns (velocities, biases) a line, `#` header lines.
pub fn read_asl_trajectory(path: &Path) -> Result<Trajectory, RobotError> {
    asl_trajectory(path, &read_text(path)?)
}

fn asl_trajectory(path: &Path, text: &str) -> Result<Trajectory, RobotError> {
    let mut samples = Vec::new();
    for (line, l) in data_lines(text) {
        let bad = |what: String| RobotError::BadLine {
            path: path.to_path_buf(),
            line,
            what,
        };
        let fields: Vec<&str> = l.split(',').map(str::trim).collect();
        if fields.len() < 8 {
            return Err(bad(format!(
                "expected at least 8 comma-separated values (t_ns, px, py, pz, qw, qx, qy, qz), found {}",
                fields.len()
            )));
        }
        let ns: u64 = fields[0]
            .parse()
            .map_err(|_| bad(format!("{:?} is not a timestamp in nanoseconds", fields[0])))?;
        let mut v = [0.0; 7];
        for (o, f) in v.iter_mut().zip(&fields[1..8]) {
            *o = f
                .parse::<f64>()
                .ok()
                .filter(|v| v.is_finite())
                .ok_or_else(|| bad(format!("{f:?} is not a number")))?;
        }
        let [x, y, z, qw, qx, qy, qz] = v;
        let pose = Pose {
            translation: [x, y, z],
            rotation: [qx, qy, qz, qw],
        };
        samples.push(PoseSample {
            stamp: ns_to_seconds(ns),
            position: [x, y, z],
            yaw: pose.yaw(),
        });
    }
    Ok(Trajectory::new(samples))
}

/// Reads a KITTI pose file (a 3x4 `[R | t]` a line, the pose of frame i) stamped by `times`. KITTI's poses are
/// the left camera's in the first camera's frame (x right, y down, z forward); they are turned into the
/// robot's frame (x forward, y left, z up), so that the car drives in the (x, y) plane and its heading is the
/// yaw about z: position `(t_z, −t_x, −t_y)`, yaw `atan2(−R₀₂, R₂₂)`.
pub fn read_kitti_poses(path: &Path, times: &[f64]) -> Result<Trajectory, RobotError> {
    let text = read_text(path)?;
    let mut samples = Vec::new();
    for (i, (line, l)) in data_lines(&text).enumerate() {
        let m = parse_numbers::<12>(path, line, l)?;
        let Some(&stamp) = times.get(i) else {
            return Err(RobotError::BadLine {
                path: path.to_path_buf(),
                line,
                what: format!(
                    "pose of frame {i}, but times.txt has {} frames",
                    times.len()
                ),
            });
        };
        samples.push(PoseSample {
            stamp,
            position: [m[11], -m[3], -m[7]],
            yaw: (-m[2]).atan2(m[10]),
        });
    }
    Ok(Trajectory::new(samples))
}

#[cfg(test)]
mod tests {
    use super::*;
    use approx::assert_relative_eq;

    fn sample(stamp: f64, x: f64, yaw: f64) -> PoseSample {
        PoseSample {
            stamp,
            position: [x, 0.0, 0.0],
            yaw,
        }
    }

    #[test]
    fn yaw_takes_the_shortest_arc_across_pi() {
        // 3.0 rad to -3.0 rad is 0.283 rad through pi, not 6 rad through 0: the midpoint is pi.
        let t = Trajectory::new(vec![sample(0.0, 0.0, 3.0), sample(1.0, 2.0, -3.0)]);
        let (p, yaw) = t.interpolate(0.5, 2.0).unwrap();
        assert_relative_eq!(p[0], 1.0);
        assert_relative_eq!(wrap_angle(yaw - PI), 0.0, epsilon = 1e-12);
    }

    #[test]
    fn skip_reasons() {
        let t = Trajectory::new(vec![
            sample(0.0, 0.0, 0.0),
            sample(1.0, 1.0, 0.0),
            sample(2.0, 2.0, 0.0),
        ]);
        assert_eq!(t.interpolate(-0.1, 0.5), Err(SkipReason::BeforeFirst));
        assert_eq!(t.interpolate(2.1, 0.5), Err(SkipReason::AfterLast));
        assert_eq!(t.interpolate(1.5, 0.5), Err(SkipReason::Gap));
        assert_eq!(t.interpolate(2.0, 0.5), Ok(([2.0, 0.0, 0.0], 0.0)));
    }

    #[test]
    fn composing_rotates_the_child_translation() {
        // parent->mid: 90 deg about z at (1, 0, 0); mid->child: (1, 0, 0): child at (1, 1, 0).
        let h = std::f64::consts::FRAC_PI_4;
        let a = Pose {
            translation: [1.0, 0.0, 0.0],
            rotation: [0.0, 0.0, h.sin(), h.cos()],
        };
        let b = Pose {
            translation: [1.0, 0.0, 0.0],
            rotation: Pose::IDENTITY.rotation,
        };
        let c = a.then(&b);
        assert_relative_eq!(c.translation[0], 1.0, epsilon = 1e-12);
        assert_relative_eq!(c.translation[1], 1.0, epsilon = 1e-12);
        assert_relative_eq!(c.yaw(), 2.0 * h, epsilon = 1e-12);
    }
}
