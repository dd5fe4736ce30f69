//! Pictures of plans as SVG, written by hand (no dependency): the toy, the Panda-Shelf arm and
//! PushT from above. `pachs render` and the Python package (`pachs.draw.plan_svg`) draw with
//! these. [`PandaPicture`] and [`panda_chain`] are the Panda's picture as data (world
//! coordinates), for drawings made elsewhere (the Python environments' rasters).

use crate::domain::toy::{ToyDomain, ToyState};
use crate::search::Plan;
use std::fmt::Write;

/// One plan to draw.
pub struct Trace<'a> {
    /// Legend text.
    pub label: String,
    /// Stroke colour (any SVG colour).
    pub color: &'a str,
    /// The plan.
    pub plan: &'a Plan<ToyState>,
}

/// Draws the box, the discs, the start, the goal disc and every trace; `px` pixels per unit.
pub fn toy_svg(domain: &ToyDomain, traces: &[Trace<'_>], px: f64) -> String {
    let c = domain.config();
    let (w, h) = (c.width * px, c.height * px);
    let legend_h = 22.0 * traces.len() as f64 + 10.0;
    let y = |v: f64| h - v * px; // y up
    let mut s = String::new();
    let _ = writeln!(
        s,
        r#"<svg xmlns="http://www.w3.org/2000/svg" width="{}" height="{}" viewBox="0 0 {} {}" font-family="sans-serif" font-size="13">"#,
        w,
        h + legend_h,
        w,
        h + legend_h
    );
    let _ = writeln!(
        s,
        r##"<rect x="0" y="0" width="{w}" height="{h}" fill="#fbfbf8" stroke="#333" stroke-width="2"/>"##
    );
    for d in &c.obstacles {
        let _ = writeln!(
            s,
            r##"<circle cx="{:.2}" cy="{:.2}" r="{:.2}" fill="#8a8a8a"/>"##,
            d.x * px,
            y(d.y),
            d.r * px
        );
    }
    let _ = writeln!(
        s,
        r##"<circle cx="{:.2}" cy="{:.2}" r="{:.2}" fill="#7bd389" fill-opacity="0.5" stroke="#2f8f46" stroke-width="2"/>"##,
        c.goal[0] * px,
        y(c.goal[1]),
        c.goal_radius * px
    );
    for t in traces {
        let pts: Vec<String> = t
            .plan
            .states
            .iter()
            .map(|st| format!("{:.2},{:.2}", st.x * px, y(st.y)))
            .collect();
        let _ = writeln!(
            s,
            r#"<polyline points="{}" fill="none" stroke="{}" stroke-width="3" stroke-linejoin="round" stroke-opacity="0.85"/>"#,
            pts.join(" "),
            t.color
        );
        if let Some(last) = t.plan.states.last() {
            let _ = writeln!(
                s,
                r#"<circle cx="{:.2}" cy="{:.2}" r="4" fill="{}"/>"#,
                last.x * px,
                y(last.y),
                t.color
            );
        }
    }
    let _ = writeln!(
        s,
        r##"<circle cx="{:.2}" cy="{:.2}" r="6" fill="#1f4e9c"/>"##,
        c.start[0] * px,
        y(c.start[1])
    );
    for (i, t) in traces.iter().enumerate() {
        let ly = h + 20.0 + 22.0 * i as f64;
        let _ = writeln!(
            s,
            r#"<line x1="10" y1="{:.1}" x2="40" y2="{:.1}" stroke="{}" stroke-width="3"/>"#,
            ly - 4.0,
            ly - 4.0,
            t.color
        );
        let _ = writeln!(s, r#"<text x="48" y="{ly:.1}">{}</text>"#, escape(&t.label));
    }
    s.push_str("</svg>\n");
    s
}

fn escape(t: &str) -> String {
    t.replace('&', "&amp;")
        .replace('<', "&lt;")
        .replace('>', "&gt;")
}

/// The indices of at most `k` (>= 2) of `n` steps, evenly spaced, the first and last included.
fn evenly_spaced(n: usize, k: usize) -> Vec<usize> {
    if n <= k {
        (0..n).collect()
    } else {
        (0..k).map(|i| i * (n - 1) / (k - 1)).collect()
    }
}

/// Three orthographic views (top: x-y, front: y-z, side: x-z) of a Panda plan: the scene's
/// obstacles, the arm's link chain at evenly spaced steps fading in over time, the TCP path and
/// the goal.
pub fn panda_svg(
    domain: &crate::domain::panda::PandaDomain,
    plan: &Plan<[f64; 7]>,
    title: &str,
) -> String {
    let px = 260.0; // pixels per metre
    let views: [PandaView; 3] = [
        ("top (x right, y up)", 0, 1, [-0.4, 1.1, -0.65, 0.65]),
        ("front (y right, z up)", 1, 2, [-0.65, 0.65, -0.1, 1.15]),
        ("side (x right, z up)", 0, 2, [-0.4, 1.1, -0.1, 1.15]),
    ];
    let chains = arm_chains(plan);
    let shown = evenly_spaced(plan.states.len(), 8);
    let mut s = String::new();
    let widths: Vec<f64> = views.iter().map(|v| (v.3[1] - v.3[0]) * px).collect();
    let height = views
        .iter()
        .map(|v| (v.3[3] - v.3[2]) * px)
        .fold(0.0, f64::max);
    let total_w: f64 = widths.iter().sum::<f64>() + 20.0 * (views.len() as f64 + 1.0);
    let _ = writeln!(
        s,
        r#"<svg xmlns="http://www.w3.org/2000/svg" width="{:.0}" height="{:.0}" font-family="sans-serif" font-size="13">"#,
        total_w,
        height + 90.0
    );
    let _ = writeln!(s, r#"<text x="20" y="20">{}</text>"#, escape(title));
    let mut x0 = 20.0;
    for (vi, view) in views.iter().enumerate() {
        panda_view(&mut s, domain, view, x0, px, &chains, &shown);
        x0 += widths[vi] + 20.0;
    }
    let _ = writeln!(
        s,
        r##"<text x="20" y="{:.0}">arm (blue, darker = later), TCP path (red), goal tolerance (green), shelf (brown), table (tan)</text>"##,
        height + 80.0
    );
    s.push_str("</svg>\n");
    s
}

/// One orthographic view of [`panda_svg`]: its name, the world axes drawn right and up, and the
/// world range shown `[right min, right max, up min, up max]`, metres.
type PandaView = (&'static str, usize, usize, [f64; 4]);

/// The arm's link chain ([`panda_chain`]) at every state of `plan`.
fn arm_chains(plan: &Plan<[f64; 7]>) -> Vec<Vec<glam::DVec3>> {
    plan.states
        .iter()
        .map(|q| {
            panda_chain(q)
                .into_iter()
                .map(glam::DVec3::from_array)
                .collect()
        })
        .collect()
}

/// The arm's link chain at configuration `q`, world coordinates (metres): the base
/// (`panda_link0`), each joint's frame origin, the flange and the TCP, in order along the arm.
pub fn panda_chain(q: &[f64; 7]) -> Vec<[f64; 3]> {
    use crate::domain::panda::kinematics::forward;
    let f = forward(q);
    let mut pts: Vec<[f64; 3]> = f.links.iter().map(|t| t.translation.to_array()).collect();
    pts.push(f.flange.translation.to_array());
    pts.push(f.tcp.translation.to_array());
    pts
}

/// A Panda-Shelf problem as a picture needs it (world coordinates, metres): the scene's
/// obstacles as the scene file writes them, each with its axis-aligned bounds, and the goal.
#[derive(Clone, Debug, serde::Serialize)]
pub struct PandaPicture {
    /// The obstacles.
    pub obstacles: Vec<PictureObstacle>,
    /// The TCP's goal position.
    pub goal: [f64; 3],
    /// How near the TCP must come.
    pub goal_tolerance: f64,
}

/// One obstacle of a [`PandaPicture`]: the scene file's fields (`type`, sizes, `xyz`, `rpy`,
/// `name`) and the world box around it, `lo`..`hi`.
#[derive(Clone, Debug, serde::Serialize)]
pub struct PictureObstacle {
    /// The obstacle as the scene has it.
    #[serde(flatten)]
    pub obstacle: crate::domain::panda::scene::Obstacle,
    /// Its world bounds' low corner.
    pub lo: [f64; 3],
    /// Its world bounds' high corner.
    pub hi: [f64; 3],
}

impl PandaPicture {
    /// The picture of `domain`'s problem.
    pub fn of(domain: &crate::domain::panda::PandaDomain) -> PandaPicture {
        PandaPicture {
            obstacles: domain
                .scene()
                .obstacles
                .iter()
                .map(|o| {
                    let (lo, hi) = world_bounds(o);
                    PictureObstacle {
                        obstacle: o.clone(),
                        lo: lo.to_array(),
                        hi: hi.to_array(),
                    }
                })
                .collect(),
            goal: domain.goal_position().to_array(),
            goal_tolerance: domain.config().goal_tolerance,
        }
    }
}

/// The world-axis-aligned bounds of an obstacle: the box around its local bounding box's
/// eight corners (exact for a sphere and an unrotated box).
fn world_bounds(o: &crate::domain::panda::scene::Obstacle) -> (glam::DVec3, glam::DVec3) {
    use crate::domain::panda::scene::Obstacle;
    use glam::DVec3;
    let pose = o.pose();
    let half = match o {
        Obstacle::Box { size, .. } => DVec3::from_array(*size) * 0.5,
        Obstacle::Cylinder { radius, height, .. } => DVec3::new(*radius, *radius, height / 2.0),
        Obstacle::Sphere { radius, .. } => DVec3::splat(*radius),
    };
    let (mut lo, mut hi) = (DVec3::INFINITY, DVec3::NEG_INFINITY);
    for c in 0..8 {
        let corner = DVec3::new(
            if c & 1 == 0 { -half.x } else { half.x },
            if c & 2 == 0 { -half.y } else { half.y },
            if c & 4 == 0 { -half.z } else { half.z },
        );
        let p = pose.transform_point3(corner);
        lo = lo.min(p);
        hi = hi.max(p);
    }
    (lo, hi)
}

/// Draws one view of [`panda_svg`] at `x0`: its frame and name, then, clipped to it, the
/// obstacles, the arm at the `shown` steps, the TCP path and the goal.
fn panda_view(
    s: &mut String,
    domain: &crate::domain::panda::PandaDomain,
    view: &PandaView,
    x0: f64,
    px: f64,
    chains: &[Vec<glam::DVec3>],
    shown: &[usize],
) {
    use glam::DVec3;
    let (name, a, b, r) = view;
    let goal = domain.goal_position();
    let width = (r[1] - r[0]) * px;
    let h = (r[3] - r[2]) * px;
    let map = |p: DVec3| (x0 + (p[*a] - r[0]) * px, 35.0 + h - (p[*b] - r[2]) * px);
    let _ = writeln!(
        s,
        r##"<rect x="{x0:.1}" y="35" width="{:.1}" height="{h:.1}" fill="#fbfbf8" stroke="#333"/>"##,
        width
    );
    let _ = writeln!(
        s,
        r#"<text x="{:.1}" y="{:.1}">{name}</text>"#,
        x0 + 4.0,
        35.0 + h + 16.0
    );
    let _ = writeln!(
        s,
        r#"<svg x="{x0:.1}" y="35" width="{:.1}" height="{h:.1}" overflow="hidden"><g transform="translate({:.1},-35)">"#,
        width, -x0
    );
    for o in &domain.scene().obstacles {
        if o.name() == Some("table") && *a == 0 && *b == 1 {
            continue; // the table would cover the whole top view
        }
        panda_obstacle(s, o, *a == 0 && *b == 1, px, &map);
    }
    for (k, &i) in shown.iter().enumerate() {
        let op = 0.2 + 0.8 * (k as f64 + 1.0) / shown.len() as f64;
        let pts: Vec<String> = chains[i]
            .iter()
            .map(|p| map(*p))
            .map(|(u, v)| format!("{u:.1},{v:.1}"))
            .collect();
        let _ = writeln!(
            s,
            r##"<polyline points="{}" fill="none" stroke="#1f4e9c" stroke-width="4" stroke-linejoin="round" stroke-opacity="{op:.2}"/>"##,
            pts.join(" ")
        );
    }
    let tcp: Vec<String> = chains
        .iter()
        .map(|c| map(*c.last().expect("chain")))
        .map(|(u, v)| format!("{u:.1},{v:.1}"))
        .collect();
    let _ = writeln!(
        s,
        r##"<polyline points="{}" fill="none" stroke="#d1495b" stroke-width="2"/>"##,
        tcp.join(" ")
    );
    let (gx, gy) = map(goal);
    let _ = writeln!(
        s,
        r##"<circle cx="{gx:.1}" cy="{gy:.1}" r="{:.1}" fill="#7bd389" fill-opacity="0.6" stroke="#2f8f46"/>"##,
        domain.config().goal_tolerance * px
    );
    s.push_str("</g></svg>\n");
}

/// Draws one obstacle of a Panda scene through `map`: a sphere (and, in the top view, a
/// cylinder) as a disc, anything else as its world bounds ([`world_bounds`]) projected.
fn panda_obstacle(
    s: &mut String,
    o: &crate::domain::panda::scene::Obstacle,
    top_view: bool,
    px: f64,
    map: &impl Fn(glam::DVec3) -> (f64, f64),
) {
    use crate::domain::panda::scene::Obstacle;
    let pose = o.pose();
    match o {
        Obstacle::Sphere { radius, .. } => {
            let (cx, cy) = map(pose.translation);
            let _ = writeln!(
                s,
                r##"<circle cx="{cx:.1}" cy="{cy:.1}" r="{:.1}" fill="#9a9a9a" fill-opacity="0.6"/>"##,
                radius * px
            );
        }
        Obstacle::Cylinder { radius, height, .. } if top_view => {
            let (cx, cy) = map(pose.translation);
            let _ = (height,);
            let _ = writeln!(
                s,
                r##"<circle cx="{cx:.1}" cy="{cy:.1}" r="{:.1}" fill="#6d5a44" fill-opacity="0.8"/>"##,
                radius * px
            );
        }
        _ => {
            // The world bounds, projected.
            let (b_lo, b_hi) = world_bounds(o);
            let (u0, v0) = map(b_lo);
            let (u1, v1) = map(b_hi);
            let (lo, hi) = ((u0.min(u1), v0.min(v1)), (u0.max(u1), v0.max(v1)));
            let fill = if o.name() == Some("table") {
                "#d9cbb3"
            } else {
                "#8b6f4e"
            };
            let _ = writeln!(
                s,
                r#"<rect x="{:.1}" y="{:.1}" width="{:.1}" height="{:.1}" fill="{fill}" fill-opacity="0.55"/>"#,
                lo.0,
                lo.1,
                (hi.0 - lo.0).max(1.0),
                (hi.1 - lo.1).max(1.0)
            );
        }
    }
}

/// The PushT picture's frame: workspace coordinates to pixels (y up, 30 px of title above).
struct PushTCanvas {
    /// The workspace `[x min, y min, x max, y max]`, metres.
    ws: [f64; 4],
    /// Pixels per metre.
    px: f64,
    /// The workspace's height, pixels.
    h: f64,
}

impl PushTCanvas {
    /// The pixel position of the workspace point `p`.
    fn map(&self, p: [f64; 2]) -> (f64, f64) {
        let (ws, px, h) = (self.ws, self.px, self.h);
        ((p[0] - ws[0]) * px, 30.0 + h - (p[1] - ws[1]) * px)
    }

    /// The SVG `points` of the workspace points `pts`.
    fn poly(&self, pts: &[[f64; 2]]) -> String {
        pts.iter()
            .map(|p| self.map(*p))
            .map(|(x, y)| format!("{x:.1},{y:.1}"))
            .collect::<Vec<_>>()
            .join(" ")
    }
}

/// A PushT plan from above: the workspace, obstacles, the goal T outlined, the block's poses
/// fading in over time, and the pusher's path.
pub fn pusht_svg(
    domain: &crate::domain::pusht::PushTDomain,
    plan: &Plan<crate::domain::pusht::PushTState>,
    title: &str,
) -> String {
    use crate::domain::pusht::geometry::t_polygons;
    let c = domain.config();
    let ws = c.workspace;
    let px = 1100.0;
    let (w, h) = ((ws[2] - ws[0]) * px, (ws[3] - ws[1]) * px);
    let canvas = PushTCanvas { ws, px, h };
    let mut s = String::new();
    let _ = writeln!(
        s,
        r#"<svg xmlns="http://www.w3.org/2000/svg" width="{:.0}" height="{:.0}" font-family="sans-serif" font-size="13">"#,
        w + 20.0,
        h + 70.0
    );
    let _ = writeln!(
        s,
        r#"<text x="10" y="20" font-size="10.5">{}</text>"#,
        escape(title)
    );
    let _ = writeln!(
        s,
        r##"<rect x="0" y="30" width="{w:.1}" height="{h:.1}" fill="#fbfbf8" stroke="#333" stroke-width="2"/>"##
    );
    pusht_obstacles(&mut s, &c.obstacles, &canvas);
    pusht_block_poses(&mut s, plan, &canvas);
    for r in t_polygons(&c.goal) {
        let _ = writeln!(
            s,
            r##"<polygon points="{}" fill="none" stroke="#2f8f46" stroke-width="3" stroke-dasharray="6 3"/>"##,
            canvas.poly(&r)
        );
    }
    let path: Vec<[f64; 2]> = plan.states.iter().map(|st| st.pusher).collect();
    let _ = writeln!(
        s,
        r##"<polyline points="{}" fill="none" stroke="#d1495b" stroke-width="2"/>"##,
        canvas.poly(&path)
    );
    if let Some(first) = path.first() {
        let (x, y) = canvas.map(*first);
        let _ = writeln!(
            s,
            r##"<circle cx="{x:.1}" cy="{y:.1}" r="{:.1}" fill="#d1495b"/>"##,
            c.physics.pusher_radius * px
        );
    }
    let _ = writeln!(
        s,
        r##"<text x="10" y="{:.0}" font-size="11">block: start (pale), outlines over time, end (solid); goal (green, dashed); pusher path (red, dot = start); obstacles (grey)</text>"##,
        h + 55.0
    );
    s.push_str("</svg>\n");
    s
}

/// Draws the PushT obstacles (discs and rotated boxes) in grey.
fn pusht_obstacles(
    s: &mut String,
    obstacles: &[crate::domain::pusht::physics::Obstacle2],
    canvas: &PushTCanvas,
) {
    use crate::domain::pusht::physics::Obstacle2;
    for o in obstacles {
        match *o {
            Obstacle2::Disc { center, radius } => {
                let (x, y) = canvas.map(center);
                let _ = writeln!(
                    s,
                    r##"<circle cx="{x:.1}" cy="{y:.1}" r="{:.1}" fill="#8a8a8a"/>"##,
                    radius * canvas.px
                );
            }
            Obstacle2::Box { center, half, yaw } => {
                let p = crate::domain::pusht::geometry::Pose2::new(center[0], center[1], yaw);
                let corners = [
                    [-half[0], -half[1]],
                    [half[0], -half[1]],
                    [half[0], half[1]],
                    [-half[0], half[1]],
                ]
                .map(|q| p.apply(q));
                let _ = writeln!(
                    s,
                    r##"<polygon points="{}" fill="#8a8a8a"/>"##,
                    canvas.poly(&corners)
                );
            }
        }
    }
}

/// Draws the block at up to 12 evenly spaced states of `plan`: the first pale, the last
/// solid, the others as outlines fading in over time.
fn pusht_block_poses(
    s: &mut String,
    plan: &Plan<crate::domain::pusht::PushTState>,
    canvas: &PushTCanvas,
) {
    use crate::domain::pusht::geometry::t_polygons;
    let shown = evenly_spaced(plan.states.len(), 12);
    for (k, &i) in shown.iter().enumerate() {
        let last = k + 1 == shown.len();
        let op = 0.15 + 0.6 * (k as f64 + 1.0) / shown.len() as f64;
        for r in t_polygons(&plan.states[i].block) {
            if k == 0 {
                let _ = writeln!(
                    s,
                    r##"<polygon points="{}" fill="#9aa9c4" fill-opacity="0.5" stroke="#1f4e9c" stroke-width="1"/>"##,
                    canvas.poly(&r)
                );
            } else if last {
                let _ = writeln!(
                    s,
                    r##"<polygon points="{}" fill="#1f4e9c" fill-opacity="0.8" stroke="#1f4e9c" stroke-width="1"/>"##,
                    canvas.poly(&r)
                );
            } else {
                let _ = writeln!(
                    s,
                    r##"<polygon points="{}" fill="none" stroke="#1f4e9c" stroke-opacity="{op:.2}" stroke-width="1.5"/>"##,
                    canvas.poly(&r)
                );
            }
        }
    }
}
