//! The T block's geometry and the exact overlap of two T poses.
//!
//! Geometry of ManiSkill's PushT-v1 task, in metres: a crossbar 0.20 x 0.05 and a stem
//! 0.05 x 0.15, the stem centred on the crossbar. The block frame is ManiSkill's: its origin is
//! on the T's axis 0.0375 m from the crossbar's centre towards the stem (the point
//! `create_tee`'s comment calls the centre of mass), and at yaw 0 the crossbar lies along x and
//! the stem points to **+y**. The T's true centre of mass (its area centroid, which both
//! rapier here and PhysX in ManiSkill compute from the two boxes) is 5.36 mm further along the
//! stem, at (0, +0.00536): measured on the live ManiSkill T, and [`CENTROID`] here. ManiSkill's
//! `create_tee` (mani_skill/envs/tasks/tabletop/push_t.py) places the crossbar box at
//! `(0, -com_y)` and the stem box at `(0, 4 * 0.025 - com_y)` with `com_y = 0.0375`, so the
//! crossbar's centre is at (0, -0.0375) and the stem's at (0, +0.0625); the stem's tip is at
//! (0, 0.1375). Yaws (the block's, the goal's 5 pi / 3) are measured in this frame, so a pose
//! names the same placement here as in ManiSkill. (Layout version 1 of the observation used the
//! T turned by half a turn; models of that frame are refused.)
//!
//! Overlap is `area(block T ∩ goal T) / area(goal T)`, computed by clipping: the block's two
//! rectangles are expressed in the goal's frame (where the goal's rectangles are axis-aligned)
//! and clipped against each goal rectangle (Sutherland-Hodgman with inclusive half-planes), the
//! four pieces' shoelace areas summed. The two rectangles of a T only share an edge, so the sum
//! counts nothing twice; identical poses give exactly 1.0 (the transform is then the identity
//! and nothing is clipped), coincident edges give zero-area slivers that are dropped.

use serde::{Deserialize, Serialize};

/// Crossbar length (x) and width (y).
pub const CROSSBAR: [f64; 2] = [0.20, 0.05];
/// Stem width (x) and length (y).
pub const STEM: [f64; 2] = [0.05, 0.15];
/// Distance from the crossbar's centre to the block origin, towards the stem (ManiSkill's
/// `com_y`; not the centre of mass, see [`CENTROID`]).
pub const ORIGIN_OFFSET: f64 = 0.0375;

/// The two rectangles of the T in the block frame, (centre, half extents): the crossbar below
/// the origin, the stem above it (ManiSkill's `create_tee`).
pub const RECTS: [([f64; 2], [f64; 2]); 2] = [
    (
        [0.0, -ORIGIN_OFFSET],
        [CROSSBAR[0] / 2.0, CROSSBAR[1] / 2.0],
    ),
    (
        [0.0, -ORIGIN_OFFSET + CROSSBAR[1] / 2.0 + STEM[1] / 2.0],
        [STEM[0] / 2.0, STEM[1] / 2.0],
    ),
];

/// Area of the T.
pub const AREA: f64 = CROSSBAR[0] * CROSSBAR[1] + STEM[0] * STEM[1];

/// The T's area centroid (its centre of mass at uniform density) in the block frame:
/// (0, 0.00536). The block frame's origin is not the centre of mass (see the module docs).
pub const CENTROID: [f64; 2] = [
    0.0,
    (CROSSBAR[0] * CROSSBAR[1] * RECTS[0].0[1] + STEM[0] * STEM[1] * RECTS[1].0[1]) / AREA,
];

/// A planar pose: position and yaw.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct Pose2 {
    /// x, metres.
    pub x: f64,
    /// y, metres.
    pub y: f64,
    /// Yaw, radians.
    pub yaw: f64,
}

impl Pose2 {
    /// A pose.
    pub const fn new(x: f64, y: f64, yaw: f64) -> Self {
        Pose2 { x, y, yaw }
    }
    /// Maps a point of this frame to the world.
    pub fn apply(&self, p: [f64; 2]) -> [f64; 2] {
        let (s, c) = self.yaw.sin_cos();
        [self.x + c * p[0] - s * p[1], self.y + s * p[0] + c * p[1]]
    }
    /// Maps a world point into this frame.
    pub fn inverse_apply(&self, p: [f64; 2]) -> [f64; 2] {
        let (s, c) = self.yaw.sin_cos();
        let (dx, dy) = (p[0] - self.x, p[1] - self.y);
        [c * dx + s * dy, -s * dx + c * dy]
    }
    /// `other` expressed in this pose's frame.
    pub fn relative(&self, other: &Pose2) -> Pose2 {
        let p = self.inverse_apply([other.x, other.y]);
        Pose2 {
            x: p[0],
            y: p[1],
            yaw: wrap_angle(other.yaw - self.yaw),
        }
    }
}

/// Wraps an angle into `(-pi, pi]`.
pub fn wrap_angle(a: f64) -> f64 {
    let t = std::f64::consts::TAU;
    let mut r = a % t;
    if r > std::f64::consts::PI {
        r -= t;
    } else if r <= -std::f64::consts::PI {
        r += t;
    }
    r
}

/// Corners (counter-clockwise) of a rectangle `(centre, half)` of the block frame, placed by
/// `pose`.
pub fn rect_corners(pose: &Pose2, center: [f64; 2], half: [f64; 2]) -> [[f64; 2]; 4] {
    [
        [-half[0], -half[1]],
        [half[0], -half[1]],
        [half[0], half[1]],
        [-half[0], half[1]],
    ]
    .map(|c| pose.apply([center[0] + c[0], center[1] + c[1]]))
}

/// The T's two rectangles at `pose`, as corner lists.
pub fn t_polygons(pose: &Pose2) -> [[[f64; 2]; 4]; 2] {
    [
        rect_corners(pose, RECTS[0].0, RECTS[0].1),
        rect_corners(pose, RECTS[1].0, RECTS[1].1),
    ]
}

/// Shoelace area of a polygon (positive when counter-clockwise).
pub fn polygon_area(p: &[[f64; 2]]) -> f64 {
    let n = p.len();
    if n < 3 {
        return 0.0;
    }
    let mut s = 0.0;
    for i in 0..n {
        let (a, b) = (p[i], p[(i + 1) % n]);
        s += a[0] * b[1] - b[0] * a[1];
    }
    0.5 * s
}

/// Clips `poly` to the axis-aligned box `[lo, hi]` (inclusive half-planes).
fn clip_to_box(poly: &[[f64; 2]], lo: [f64; 2], hi: [f64; 2]) -> Vec<[f64; 2]> {
    let mut out: Vec<[f64; 2]> = poly.to_vec();
    // (axis, bound, keep >= bound?)
    for (axis, bound, keep_above) in [
        (0, lo[0], true),
        (0, hi[0], false),
        (1, lo[1], true),
        (1, hi[1], false),
    ] {
        if out.is_empty() {
            break;
        }
        let inside = |p: &[f64; 2]| {
            if keep_above {
                p[axis] >= bound
            } else {
                p[axis] <= bound
            }
        };
        let input = std::mem::take(&mut out);
        let n = input.len();
        for i in 0..n {
            let cur = input[i];
            let prev = input[(i + n - 1) % n];
            let (ci, pi) = (inside(&cur), inside(&prev));
            if ci != pi {
                // The edge crosses the line: the crossing point, with the clipped coordinate
                // set exactly to the bound.
                let t = (bound - prev[axis]) / (cur[axis] - prev[axis]);
                let other = 1 - axis;
                let mut x = [0.0; 2];
                x[axis] = bound;
                x[other] = prev[other] + t * (cur[other] - prev[other]);
                out.push(x);
            }
            if ci {
                out.push(cur);
            }
        }
    }
    out
}

/// Area of `T(block) ∩ T(goal)`, exactly (to rounding), by clipping.
pub fn intersection_area(block: &Pose2, goal: &Pose2) -> f64 {
    // Work in the goal frame, where the goal's rectangles are axis-aligned boxes.
    let rel = goal.relative(block);
    let rel = Pose2 {
        yaw: if rel.yaw == 0.0 { 0.0 } else { rel.yaw },
        ..rel
    };
    let mut total = 0.0;
    for (bc, bh) in RECTS {
        let poly = rect_corners(&rel, bc, bh);
        for (gc, gh) in RECTS {
            let lo = [gc[0] - gh[0], gc[1] - gh[1]];
            let hi = [gc[0] + gh[0], gc[1] + gh[1]];
            let piece = clip_to_box(&poly, lo, hi);
            let a = polygon_area(&piece).abs();
            // Slivers along coincident edges have zero area; drop their rounding residue.
            if a > 1e-15 {
                total += a;
            }
        }
    }
    total
}

/// The goal T's area as the clipping computes it (the same arithmetic, so that identical
/// poses give exactly 1.0).
fn goal_area() -> f64 {
    let id = Pose2::new(0.0, 0.0, 0.0);
    RECTS
        .iter()
        .map(|(c, h)| polygon_area(&rect_corners(&id, *c, *h)).abs())
        .sum()
}

/// `area(block T ∩ goal T) / area(goal T)`, in `[0, 1]`.
pub fn overlap(block: &Pose2, goal: &Pose2) -> f64 {
    (intersection_area(block, goal) / goal_area()).clamp(0.0, 1.0)
}

/// Signed distance from point `p` (world) to the T at `pose` (negative inside).
pub fn t_signed_distance(pose: &Pose2, p: [f64; 2]) -> f64 {
    let l = pose.inverse_apply(p);
    RECTS
        .iter()
        .map(|(c, h)| {
            let q = [(l[0] - c[0]).abs() - h[0], (l[1] - c[1]).abs() - h[1]];
            let outside = (q[0].max(0.0).powi(2) + q[1].max(0.0).powi(2)).sqrt();
            outside + q[0].max(q[1]).min(0.0)
        })
        .fold(f64::INFINITY, f64::min)
}

/// How far the T at `pose` extends from its origin in direction `u` (unit vector, world).
pub fn support(pose: &Pose2, u: [f64; 2]) -> f64 {
    t_polygons(pose)
        .iter()
        .flatten()
        .map(|c| (c[0] - pose.x) * u[0] + (c[1] - pose.y) * u[1])
        .fold(f64::NEG_INFINITY, f64::max)
}

/// Side of ManiSkill PushT-v1's success raster, pixels.
pub const RASTER_RES: usize = 64;
/// Half the side of the raster's square, metres (the raster covers 0.3 m x 0.3 m).
pub const RASTER_HALF_WIDTH: f64 = 0.15;

/// ManiSkill PushT-v1's success measure, `pseudo_render_intersection` (`push_t.py`, mani-skill
/// 3.0.1), reimplemented from its description: the goal T is rasterised once into a 64 x 64
/// mask over 0.3 m x 0.3 m of the goal frame (each box's corner coordinates scaled by
/// 32 / 0.15, offset by 32 and truncated to integers; the boxes filled over the half-open index
/// ranges; rows flipped), the centres of the mask's pixels are carried by the block's pose into
/// the goal frame and truncated back to pixel indices, and the answer is
/// `|marked & mask| / |mask|`. Its flip and truncation put every pixel one row above where it
/// came from, so a block exactly on its goal scores 782 / 825 = 0.948, and 1.0 only a few
/// millimetres towards the crossbar; ManiSkill calls `>= 0.9` success.
pub fn maniskill_intersection(block: &Pose2, goal: &Pose2) -> f64 {
    // The mask and its pixels are constants: built once (the goal test runs on every edge).
    type Mask = ([[bool; RASTER_RES]; RASTER_RES], Vec<(usize, usize)>);
    static MASK: std::sync::OnceLock<Mask> = std::sync::OnceLock::new();
    let (mask, pixels) = MASK.get_or_init(|| {
        let m = raster_mask();
        let on = (0..RASTER_RES)
            .flat_map(|i| (0..RASTER_RES).map(move |j| (i, j)))
            .filter(|&(i, j)| m[i][j])
            .collect();
        (m, on)
    });
    let scale = (RASTER_RES / 2) as f64 / RASTER_HALF_WIDTH;
    let half = (RASTER_RES / 2) as f64;
    let n = RASTER_RES as i64;
    let mut marked = [[false; RASTER_RES]; RASTER_RES];
    let mut hit = 0usize;
    for &(i, j) in pixels {
        // The pixel's centre in the block frame (ManiSkill's `uv_grid`).
        let u = (j as f64 - half + 0.5) / scale;
        let v = (-(i as f64 - half) + 0.5) / scale;
        let g = goal.inverse_apply(block.apply([u, v]));
        // `.long()` truncates towards zero; out-of-range indices go to (0, 0), a pixel
        // outside the mask.
        let (xi, yi) = ((g[0] * scale + half) as i64, (g[1] * scale + half) as i64);
        if (0..n).contains(&xi) && (0..n).contains(&yi) {
            let (r, c) = (RASTER_RES - 1 - yi as usize, xi as usize);
            if !marked[r][c] {
                marked[r][c] = true;
                hit += usize::from(mask[r][c]);
            }
        }
    }
    hit as f64 / pixels.len() as f64
}

/// The goal T's raster ([`maniskill_intersection`]), row-major, row 0 at the top (+y).
pub fn raster_mask() -> [[bool; RASTER_RES]; RASTER_RES] {
    let scale = (RASTER_RES / 2) as f64 / RASTER_HALF_WIDTH;
    let half = (RASTER_RES / 2) as f64;
    let idx = |v: f64| (v * scale + half) as i64 as usize;
    let mut m = [[false; RASTER_RES]; RASTER_RES];
    for (c, h) in RECTS {
        let (x0, x1) = (idx(c[0] - h[0]), idx(c[0] + h[0]));
        let (y0, y1) = (idx(c[1] - h[1]), idx(c[1] + h[1]));
        for y in y0..y1 {
            // ManiSkill fills the transposed image, then flips its rows.
            m[RASTER_RES - 1 - y][x0..x1].fill(true);
        }
    }
    m
}
