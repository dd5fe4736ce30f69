//! Pictures of toy plans as SVG, written by hand (no dependency).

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
    let _ = writeln!(s, r#"<svg xmlns="http://www.w3.org/2000/svg" width="{}" height="{}" viewBox="0 0 {} {}" font-family="sans-serif" font-size="13">"#, w, h + legend_h, w, h + legend_h);
    let _ = writeln!(s, r##"<rect x="0" y="0" width="{w}" height="{h}" fill="#fbfbf8" stroke="#333" stroke-width="2"/>"##);
    for d in &c.obstacles {
        let _ = writeln!(s, r##"<circle cx="{:.2}" cy="{:.2}" r="{:.2}" fill="#8a8a8a"/>"##, d.x * px, y(d.y), d.r * px);
    }
    let _ = writeln!(s, r##"<circle cx="{:.2}" cy="{:.2}" r="{:.2}" fill="#7bd389" fill-opacity="0.5" stroke="#2f8f46" stroke-width="2"/>"##, c.goal[0] * px, y(c.goal[1]), c.goal_radius * px);
    for t in traces {
        let pts: Vec<String> = t.plan.states.iter().map(|st| format!("{:.2},{:.2}", st.x * px, y(st.y))).collect();
        let _ = writeln!(s, r#"<polyline points="{}" fill="none" stroke="{}" stroke-width="3" stroke-linejoin="round" stroke-opacity="0.85"/>"#, pts.join(" "), t.color);
        if let Some(last) = t.plan.states.last() {
            let _ = writeln!(s, r#"<circle cx="{:.2}" cy="{:.2}" r="4" fill="{}"/>"#, last.x * px, y(last.y), t.color);
        }
    }
    let _ = writeln!(s, r##"<circle cx="{:.2}" cy="{:.2}" r="6" fill="#1f4e9c"/>"##, c.start[0] * px, y(c.start[1]));
    for (i, t) in traces.iter().enumerate() {
        let ly = h + 20.0 + 22.0 * i as f64;
        let _ = writeln!(s, r#"<line x1="10" y1="{:.1}" x2="40" y2="{:.1}" stroke="{}" stroke-width="3"/>"#, ly - 4.0, ly - 4.0, t.color);
        let _ = writeln!(s, r#"<text x="48" y="{ly:.1}">{}</text>"#, escape(&t.label));
    }
    s.push_str("</svg>\n");
    s
}

fn escape(t: &str) -> String {
    t.replace('&', "&amp;").replace('<', "&lt;").replace('>', "&gt;")
}
