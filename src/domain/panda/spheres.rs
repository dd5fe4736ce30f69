//! The arm's collision spheres: our own fit, conservative (each covers part of a link's
//! collision geometry with a margin; together they cover all of it).
//!
//! The table is the data file `spheres.csv` next to this file, compiled in and parsed once
//! ([`ARM_SPHERES`]); its header says how the spheres were made
//! (`scripts/fit_panda_spheres.py`, from the collision meshes of the Panda URDF of the PyPI
//! package `example-robot-data`) and how they were checked (each link's coverage of a fresh
//! 40,000-point sample).
//!
//! Link indices: 0..=7 are `panda_link0..panda_link7`; 8 is the hand with both fingers (in the
//! `panda_hand` frame).

use std::sync::LazyLock;

/// One collision sphere, in its link's frame.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Sphere {
    /// Link index (0..=7 links, 8 hand).
    pub link: usize,
    /// Centre in the link frame, metres.
    pub center: [f64; 3],
    /// Radius, metres.
    pub radius: f64,
}

/// Number of link bodies carrying spheres (links 0..=7 and the hand).
pub const BODIES: usize = 9;

/// URDF names of the bodies, by link index.
pub const BODY_NAMES: [&str; BODIES] = [
    "panda_link0",
    "panda_link1",
    "panda_link2",
    "panda_link3",
    "panda_link4",
    "panda_link5",
    "panda_link6",
    "panda_link7",
    "panda_hand",
];

/// Number of the arm's spheres (the rows of `spheres.csv`).
pub const ARM_SPHERE_COUNT: usize = 71;

/// The sphere table as written (see the module docs).
const SPHERES_CSV: &str = include_str!("spheres.csv");

/// The arm's spheres, grouped by link: `spheres.csv`, parsed on first use.
pub static ARM_SPHERES: LazyLock<[Sphere; ARM_SPHERE_COUNT]> = LazyLock::new(|| {
    parse_table(SPHERES_CSV).unwrap_or_else(|e| panic!("src/domain/panda/spheres.csv: {e}"))
});

/// Parses the sphere table: blank lines and `#` comments skipped, the header
/// `link,x,y,z,radius`, then one sphere per row, rows grouped by link in increasing order;
/// exactly [`ARM_SPHERE_COUNT`] of them.
fn parse_table(text: &str) -> Result<[Sphere; ARM_SPHERE_COUNT], String> {
    let mut rows = text
        .lines()
        .enumerate()
        .map(|(i, l)| (i + 1, l.trim()))
        .filter(|(_, l)| !l.is_empty() && !l.starts_with('#'));
    match rows.next() {
        Some((_, "link,x,y,z,radius")) => {}
        Some((n, l)) => {
            return Err(format!(
                "line {n}: expected the header `link,x,y,z,radius`, found `{l}`"
            ))
        }
        None => return Err("no header `link,x,y,z,radius`".into()),
    }
    let mut spheres = Vec::with_capacity(ARM_SPHERE_COUNT);
    for (n, l) in rows {
        let s = parse_row(l).map_err(|e| format!("line {n}: {e}"))?;
        if spheres.last().is_some_and(|p: &Sphere| p.link > s.link) {
            return Err(format!(
                "line {n}: link {} after link {}: rows must be grouped by link",
                s.link,
                spheres.last().map_or(0, |p: &Sphere| p.link)
            ));
        }
        spheres.push(s);
    }
    let found = spheres.len();
    spheres
        .try_into()
        .map_err(|_| format!("{found} spheres, expected {ARM_SPHERE_COUNT}"))
}

/// One row `link,x,y,z,radius`: a link index below [`BODIES`], a finite centre and a finite
/// positive radius.
fn parse_row(line: &str) -> Result<Sphere, String> {
    let fields: Vec<&str> = line.split(',').map(str::trim).collect();
    let [link, x, y, z, radius] = fields[..] else {
        return Err(format!(
            "expected 5 fields (link,x,y,z,radius), found {}",
            fields.len()
        ));
    };
    let link: usize = link.parse().map_err(|e| format!("link `{link}`: {e}"))?;
    if link >= BODIES {
        return Err(format!("link {link} out of range (0..{BODIES})"));
    }
    let number = |name: &str, s: &str| match s.parse::<f64>() {
        Ok(v) if v.is_finite() => Ok(v),
        Ok(_) => Err(format!("{name} `{s}` is not finite")),
        Err(e) => Err(format!("{name} `{s}`: {e}")),
    };
    let center = [number("x", x)?, number("y", y)?, number("z", z)?];
    let radius = number("radius", radius)?;
    if radius <= 0.0 {
        return Err(format!("radius `{radius}` must be positive"));
    }
    Ok(Sphere {
        link,
        center,
        radius,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The table as it was written in Rust before it moved to `spheres.csv`.
    const OLD_ARM_SPHERES: [Sphere; 71] = [
        Sphere {
            link: 0,
            center: [-0.0983, -0.0447, 0.0322],
            radius: 0.0877,
        },
        Sphere {
            link: 0,
            center: [-0.0121, -0.0010, 0.1091],
            radius: 0.0845,
        },
        Sphere {
            link: 0,
            center: [0.0195, 0.0507, 0.0299],
            radius: 0.0872,
        },
        Sphere {
            link: 0,
            center: [0.0146, -0.0535, 0.0286],
            radius: 0.0868,
        },
        Sphere {
            link: 0,
            center: [-0.0950, 0.0443, 0.0303],
            radius: 0.0858,
        },
        Sphere {
            link: 1,
            center: [0.0396, -0.0791, -0.0485],
            radius: 0.0760,
        },
        Sphere {
            link: 1,
            center: [0.0128, 0.0346, -0.0994],
            radius: 0.0754,
        },
        Sphere {
            link: 1,
            center: [0.0102, -0.0184, 0.0003],
            radius: 0.0771,
        },
        Sphere {
            link: 1,
            center: [-0.0330, 0.0074, -0.1703],
            radius: 0.0778,
        },
        Sphere {
            link: 1,
            center: [-0.0480, -0.0139, -0.0260],
            radius: 0.0767,
        },
        Sphere {
            link: 1,
            center: [-0.0249, -0.0727, -0.1074],
            radius: 0.0760,
        },
        Sphere {
            link: 1,
            center: [-0.0025, -0.0805, 0.0053],
            radius: 0.0732,
        },
        Sphere {
            link: 1,
            center: [0.0383, -0.0180, -0.1634],
            radius: 0.0775,
        },
        Sphere {
            link: 2,
            center: [-0.0019, 0.0174, 0.0230],
            radius: 0.0704,
        },
        Sphere {
            link: 2,
            center: [-0.0480, -0.0506, 0.0618],
            radius: 0.0703,
        },
        Sphere {
            link: 2,
            center: [0.0299, -0.1696, -0.0142],
            radius: 0.0747,
        },
        Sphere {
            link: 2,
            center: [0.0239, -0.1058, 0.0747],
            radius: 0.0727,
        },
        Sphere {
            link: 2,
            center: [-0.0216, -0.0802, -0.0292],
            radius: 0.0728,
        },
        Sphere {
            link: 2,
            center: [-0.0354, -0.1683, 0.0203],
            radius: 0.0737,
        },
        Sphere {
            link: 2,
            center: [0.0491, -0.0431, 0.0112],
            radius: 0.0740,
        },
        Sphere {
            link: 2,
            center: [0.0022, 0.0015, 0.0895],
            radius: 0.0697,
        },
        Sphere {
            link: 3,
            center: [0.0950, 0.0125, 0.0023],
            radius: 0.0643,
        },
        Sphere {
            link: 3,
            center: [-0.0118, -0.0346, -0.1000],
            radius: 0.0659,
        },
        Sphere {
            link: 3,
            center: [0.0419, 0.0375, 0.0145],
            radius: 0.0671,
        },
        Sphere {
            link: 3,
            center: [0.0686, -0.0057, -0.0840],
            radius: 0.0699,
        },
        Sphere {
            link: 3,
            center: [0.0576, 0.0709, -0.0552],
            radius: 0.0698,
        },
        Sphere {
            link: 3,
            center: [-0.0083, -0.0087, -0.0213],
            radius: 0.0715,
        },
        Sphere {
            link: 3,
            center: [0.0886, 0.0782, 0.0064],
            radius: 0.0633,
        },
        Sphere {
            link: 3,
            center: [-0.0146, 0.0396, -0.0975],
            radius: 0.0707,
        },
        Sphere {
            link: 4,
            center: [-0.0080, 0.0575, 0.0767],
            radius: 0.0706,
        },
        Sphere {
            link: 4,
            center: [-0.1011, 0.0882, 0.0036],
            radius: 0.0751,
        },
        Sphere {
            link: 4,
            center: [-0.0264, -0.0305, 0.0091],
            radius: 0.0680,
        },
        Sphere {
            link: 4,
            center: [-0.0873, 0.0470, 0.0529],
            radius: 0.0760,
        },
        Sphere {
            link: 4,
            center: [-0.0329, 0.1051, -0.0076],
            radius: 0.0776,
        },
        Sphere {
            link: 4,
            center: [-0.0775, 0.0481, -0.0195],
            radius: 0.0688,
        },
        Sphere {
            link: 4,
            center: [0.0160, 0.0154, 0.0179],
            radius: 0.0685,
        },
        Sphere {
            link: 4,
            center: [-0.0013, -0.0150, 0.0717],
            radius: 0.0645,
        },
        Sphere {
            link: 5,
            center: [0.0167, 0.0878, -0.1246],
            radius: 0.0756,
        },
        Sphere {
            link: 5,
            center: [0.0283, -0.0004, -0.2237],
            radius: 0.0654,
        },
        Sphere {
            link: 5,
            center: [0.0004, 0.0972, -0.0108],
            radius: 0.0723,
        },
        Sphere {
            link: 5,
            center: [-0.0461, 0.0455, -0.0714],
            radius: 0.0744,
        },
        Sphere {
            link: 5,
            center: [0.0344, 0.0186, -0.0432],
            radius: 0.0743,
        },
        Sphere {
            link: 5,
            center: [-0.0257, -0.0226, -0.2423],
            radius: 0.0661,
        },
        Sphere {
            link: 5,
            center: [-0.0113, 0.0466, 0.0287],
            radius: 0.0732,
        },
        Sphere {
            link: 5,
            center: [-0.0022, 0.0580, -0.2073],
            radius: 0.0725,
        },
        Sphere {
            link: 5,
            center: [-0.0260, 0.0100, -0.1512],
            radius: 0.0714,
        },
        Sphere {
            link: 5,
            center: [0.0197, 0.0029, -0.1369],
            radius: 0.0740,
        },
        Sphere {
            link: 6,
            center: [0.0987, 0.0429, -0.0005],
            radius: 0.0570,
        },
        Sphere {
            link: 6,
            center: [-0.0052, -0.0346, -0.0042],
            radius: 0.0589,
        },
        Sphere {
            link: 6,
            center: [0.0872, -0.0350, -0.0295],
            radius: 0.0558,
        },
        Sphere {
            link: 6,
            center: [-0.0188, 0.0174, 0.0151],
            radius: 0.0575,
        },
        Sphere {
            link: 6,
            center: [0.1019, -0.0120, 0.0133],
            radius: 0.0571,
        },
        Sphere {
            link: 6,
            center: [0.0510, 0.0301, -0.0267],
            radius: 0.0561,
        },
        Sphere {
            link: 6,
            center: [0.0378, -0.0232, 0.0462],
            radius: 0.0594,
        },
        Sphere {
            link: 6,
            center: [0.0518, 0.0582, 0.0279],
            radius: 0.0574,
        },
        Sphere {
            link: 7,
            center: [0.0277, -0.0178, 0.0691],
            radius: 0.0494,
        },
        Sphere {
            link: 7,
            center: [-0.0124, -0.0240, 0.0794],
            radius: 0.0447,
        },
        Sphere {
            link: 7,
            center: [0.0582, 0.0268, 0.0858],
            radius: 0.0467,
        },
        Sphere {
            link: 7,
            center: [0.0256, 0.0523, 0.0784],
            radius: 0.0445,
        },
        Sphere {
            link: 7,
            center: [-0.0088, 0.0187, 0.1024],
            radius: 0.0448,
        },
        Sphere {
            link: 7,
            center: [-0.0272, 0.0107, 0.0606],
            radius: 0.0481,
        },
        Sphere {
            link: 8,
            center: [0.0002, -0.0295, 0.0962],
            radius: 0.0353,
        },
        Sphere {
            link: 8,
            center: [0.0002, 0.0096, 0.0528],
            radius: 0.0443,
        },
        Sphere {
            link: 8,
            center: [0.0000, -0.0541, 0.0606],
            radius: 0.0508,
        },
        Sphere {
            link: 8,
            center: [-0.0035, 0.0278, -0.0006],
            radius: 0.0494,
        },
        Sphere {
            link: 8,
            center: [0.0017, -0.0858, 0.0188],
            radius: 0.0536,
        },
        Sphere {
            link: 8,
            center: [-0.0151, 0.0850, 0.0311],
            radius: 0.0494,
        },
        Sphere {
            link: 8,
            center: [0.0003, 0.0501, 0.0728],
            radius: 0.0501,
        },
        Sphere {
            link: 8,
            center: [0.0074, 0.0681, 0.0227],
            radius: 0.0467,
        },
        Sphere {
            link: 8,
            center: [0.0000, -0.0338, 0.0044],
            radius: 0.0504,
        },
        Sphere {
            link: 8,
            center: [0.0000, 0.0250, 0.0953],
            radius: 0.0397,
        },
    ];

    /// `spheres.csv` parses to exactly the constants it replaced (every number bit for bit).
    #[test]
    fn parsed_table_equals_old_constants() {
        let parsed = parse_table(SPHERES_CSV).unwrap();
        for (i, (p, o)) in parsed.iter().zip(&OLD_ARM_SPHERES).enumerate() {
            assert_eq!(p.link, o.link, "sphere {i}");
            for (a, b) in p.center.iter().zip(&o.center) {
                assert_eq!(a.to_bits(), b.to_bits(), "sphere {i}");
            }
            assert_eq!(p.radius.to_bits(), o.radius.to_bits(), "sphere {i}");
        }
        assert_eq!(parsed, OLD_ARM_SPHERES);
    }

    /// A malformed table is refused with its line.
    #[test]
    fn malformed_tables_are_refused() {
        let header = "# comment\nlink,x,y,z,radius\n";
        for (row, needle) in [
            ("9,0,0,0,0.1", "line 3: link 9 out of range"),
            ("0,0,0,0", "line 3: expected 5 fields"),
            ("0,0,0,x,0.1", "line 3: z `x`"),
            ("0,0,0,0,-0.1", "line 3: radius `-0.1` must be positive"),
            ("0,0,0,NaN,0.1", "line 3: z `NaN` is not finite"),
        ] {
            let e = parse_table(&format!("{header}{row}\n")).unwrap_err();
            assert!(e.contains(needle), "{row}: {e}");
        }
        let e = parse_table("0,0,0,0,0.1\n").unwrap_err();
        assert!(e.contains("expected the header"), "{e}");
        let e = parse_table(&format!("{header}1,0,0,0,0.1\n0,0,0,0,0.1\n")).unwrap_err();
        assert!(e.contains("line 4: link 0 after link 1"), "{e}");
        let e = parse_table(&format!("{header}0,0,0,0,0.1\n")).unwrap_err();
        assert!(e.contains("1 spheres, expected 71"), "{e}");
    }
}
