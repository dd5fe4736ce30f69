//! Forward kinematics of the Franka Emika Panda, in glam.
//!
//! Modified (Craig) Denavit-Hartenberg chain with Franka's published parameters (Franka Control
//! Interface documentation, "Robot and interface specifications"):
//!
//! | joint | a (m)   | d (m) | alpha   |
//! |-------|---------|-------|---------|
//! | 1     | 0       | 0.333 | 0       |
//! | 2     | 0       | 0     | -pi/2   |
//! | 3     | 0       | 0.316 | pi/2    |
//! | 4     | 0.0825  | 0     | pi/2    |
//! | 5     | -0.0825 | 0.384 | -pi/2   |
//! | 6     | 0       | 0     | pi/2    |
//! | 7     | 0.088   | 0     | pi/2    |
//! | flange| 0       | 0.107 | 0       |
//!
//! Each joint's transform is `RotX(alpha) * TransX(a) * RotZ(q) * TransZ(d)`. The hand is
//! rotated -pi/4 about z from the flange; the TCP is 0.1034 m along the hand's z. Joint limits
//! are those of franka_description. These link frames coincide with the URDF's link frames
//! (`panda_link1` ... `panda_link8`, `panda_hand`), in which its meshes are given.

use glam::{DAffine3, DMat3, DQuat, DVec3};

/// Number of joints.
pub const DOF: usize = 7;

/// Lower joint limits, radians (franka_description).
pub const Q_MIN: [f64; DOF] = [
    -2.8973, -1.7628, -2.8973, -3.0718, -2.8973, -0.0175, -2.8973,
];
/// Upper joint limits, radians (franka_description).
pub const Q_MAX: [f64; DOF] = [2.8973, 1.7628, 2.8973, -0.0698, 2.8973, 3.7525, 2.8973];

/// The neutral configuration of the task (before clamping into the limits).
pub const NEUTRAL: [f64; DOF] = [0.0, -1.6, 0.0, -2.52, 0.0, 0.916, 0.673];

/// Modified-DH parameters `(a, d, alpha)` of joints 1..7.
const DH: [(f64, f64, f64); DOF] = [
    (0.0, 0.333, 0.0),
    (0.0, 0.0, -std::f64::consts::FRAC_PI_2),
    (0.0, 0.316, std::f64::consts::FRAC_PI_2),
    (0.0825, 0.0, std::f64::consts::FRAC_PI_2),
    (-0.0825, 0.384, -std::f64::consts::FRAC_PI_2),
    (0.0, 0.0, std::f64::consts::FRAC_PI_2),
    (0.088, 0.0, std::f64::consts::FRAC_PI_2),
];
/// Flange offset along link 7's z.
pub const FLANGE_D: f64 = 0.107;
/// TCP offset along the hand's z.
pub const TCP_D: f64 = 0.1034;

/// Clamps `q` into the joint limits.
pub fn clamp_to_limits(q: &[f64; DOF]) -> [f64; DOF] {
    std::array::from_fn(|i| q[i].clamp(Q_MIN[i], Q_MAX[i]))
}

/// Whether every joint is finite and inside its limits.
pub fn within_limits(q: &[f64; DOF]) -> bool {
    q.iter()
        .enumerate()
        .all(|(i, v)| v.is_finite() && *v >= Q_MIN[i] && *v <= Q_MAX[i])
}

/// The first joint outside its limits, if any.
pub fn first_limit_violation(q: &[f64; DOF]) -> Option<usize> {
    (0..DOF).find(|&i| !(q[i].is_finite() && q[i] >= Q_MIN[i] && q[i] <= Q_MAX[i]))
}

/// `RotX(alpha) * TransX(a) * RotZ(theta) * TransZ(d)`, written out (one matrix, no products).
#[inline]
fn dh(a: f64, d: f64, alpha: f64, theta: f64) -> DAffine3 {
    let (st, ct) = theta.sin_cos();
    // alpha is 0 or +-pi/2 here: exact cosines and sines avoid 6e-17 noise in the frames.
    let (sa, ca) = if alpha == 0.0 {
        (0.0, 1.0)
    } else if alpha > 0.0 && (alpha - std::f64::consts::FRAC_PI_2).abs() < 1e-12 {
        (1.0, 0.0)
    } else if alpha < 0.0 && (alpha + std::f64::consts::FRAC_PI_2).abs() < 1e-12 {
        (-1.0, 0.0)
    } else {
        alpha.sin_cos()
    };
    DAffine3 {
        matrix3: glam::DMat3::from_cols(
            DVec3::new(ct, st * ca, st * sa),
            DVec3::new(-st, ct * ca, ct * sa),
            DVec3::new(0.0, -sa, ca),
        ),
        translation: DVec3::new(a, -sa * d, ca * d),
    }
}

/// Poses (base frame) of every frame of the arm for one configuration.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Frames {
    /// `links[0]` is the base (`panda_link0`), `links[i]` the frame of joint `i` (`panda_link{i}`).
    pub links: [DAffine3; DOF + 1],
    /// The flange (`panda_link8`).
    pub flange: DAffine3,
    /// The hand (`panda_hand`): the flange rotated -pi/4 about z.
    pub hand: DAffine3,
    /// The TCP: 0.1034 m along the hand's z.
    pub tcp: DAffine3,
}

/// Forward kinematics: every frame's pose for configuration `q`.
pub fn forward(q: &[f64; DOF]) -> Frames {
    let mut links = [DAffine3::IDENTITY; DOF + 1];
    let mut t = DAffine3::IDENTITY;
    for i in 0..DOF {
        let (a, d, alpha) = DH[i];
        t *= dh(a, d, alpha, q[i]);
        links[i + 1] = t;
    }
    let flange = t * DAffine3::from_translation(DVec3::new(0.0, 0.0, FLANGE_D));
    let hand = flange * DAffine3::from_rotation_z(-std::f64::consts::FRAC_PI_4);
    let tcp = hand * DAffine3::from_translation(DVec3::new(0.0, 0.0, TCP_D));
    Frames {
        links,
        flange,
        hand,
        tcp,
    }
}

/// The TCP position for configuration `q`.
pub fn tcp_position(q: &[f64; DOF]) -> DVec3 {
    forward(q).tcp.translation
}

/// The 3x7 positional Jacobian of the TCP (columns: d tcp / d q_i), from the joint axes.
pub fn position_jacobian(q: &[f64; DOF]) -> [DVec3; DOF] {
    let f = forward(q);
    let p = f.tcp.translation;
    std::array::from_fn(|i| {
        let frame = f.links[i + 1];
        let axis = frame.matrix3.z_axis; // every joint turns about its frame's z
        axis.cross(p - frame.translation)
    })
}

/// A pose as position plus unit quaternion `[x, y, z, w]`.
pub fn pose_parts(t: &DAffine3) -> ([f64; 3], [f64; 4]) {
    let q = DQuat::from_mat3(&t.matrix3).normalize();
    (t.translation.to_array(), [q.x, q.y, q.z, q.w])
}

/// Position-only inverse kinematics by damped least squares from `seed`: moves the TCP to
/// `target`, staying inside the joint limits (clamped every step). Returns the configuration
/// and its remaining TCP error.
pub fn ik_position(target: DVec3, seed: &[f64; DOF], iterations: usize) -> ([f64; DOF], f64) {
    let mut q = clamp_to_limits(seed);
    let lambda2 = 1e-4;
    for _ in 0..iterations {
        let e = target - tcp_position(&q);
        if e.length() < 1e-5 {
            break;
        }
        let j = position_jacobian(&q);
        // dq = J^T (J J^T + lambda^2 I)^-1 e
        let mut jjt = DMat3::ZERO;
        for c in &j {
            jjt += DMat3::from_cols(*c * c.x, *c * c.y, *c * c.z);
        }
        jjt += DMat3::from_diagonal(DVec3::splat(lambda2));
        let y = jjt.inverse() * e;
        let mut step = [0.0; DOF];
        let mut max = 0.0f64;
        for i in 0..DOF {
            step[i] = j[i].dot(y);
            max = max.max(step[i].abs());
        }
        let scale = if max > 0.2 { 0.2 / max } else { 1.0 };
        for i in 0..DOF {
            q[i] = (q[i] + scale * step[i]).clamp(Q_MIN[i], Q_MAX[i]);
        }
    }
    let err = (target - tcp_position(&q)).length();
    (q, err)
}
