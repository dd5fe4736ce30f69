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

/// Why the sphere table did not parse (lines counted from 1, comments and blank lines
/// included).
#[derive(Clone, Debug, PartialEq, thiserror::Error)]
#[non_exhaustive]
pub enum SpheresError {
    /// The first line that is not blank or a comment is not the header.
    #[error("line {line}: expected the header `link,x,y,z,radius`, found `{found}`")]
    Header {
        /// The line.
        line: usize,
        /// What it holds.
        found: String,
    },
    /// Only blank lines and comments.
    #[error("no header `link,x,y,z,radius`")]
    NoHeader,
    /// A row that is not a sphere.
    #[error("line {line}: {error}")]
    Row {
        /// The line.
        line: usize,
        /// What is wrong with it.
        error: RowError,
    },
    /// A row of a lower link after a row of a higher one.
    #[error("line {line}: link {link} after link {after}: rows must be grouped by link")]
    Ungrouped {
        /// The line.
        line: usize,
        /// Its link.
        link: usize,
        /// The previous row's link.
        after: usize,
    },
    /// Not [`ARM_SPHERE_COUNT`] rows.
    #[error("{found} spheres, expected {ARM_SPHERE_COUNT}")]
    Count {
        /// The rows found.
        found: usize,
    },
}

/// Why one row `link,x,y,z,radius` is not a sphere.
#[derive(Clone, Debug, PartialEq, thiserror::Error)]
#[non_exhaustive]
pub enum RowError {
    /// Not five comma-separated fields.
    #[error("expected 5 fields (link,x,y,z,radius), found {found}")]
    Fields {
        /// The fields found.
        found: usize,
    },
    /// A link that is not an index.
    #[error("link `{text}`: {error}")]
    Link {
        /// The field.
        text: String,
        /// Why it is not an index.
        error: std::num::ParseIntError,
    },
    /// A link index of no body.
    #[error("link {link} out of range (0..{BODIES})")]
    LinkRange {
        /// The index.
        link: usize,
    },
    /// A coordinate or radius that is infinite or NaN.
    #[error("{field} `{text}` is not finite")]
    NotFinite {
        /// `x`, `y`, `z` or `radius`.
        field: &'static str,
        /// The field's text.
        text: String,
    },
    /// A coordinate or radius that is not a number.
    #[error("{field} `{text}`: {error}")]
    Number {
        /// `x`, `y`, `z` or `radius`.
        field: &'static str,
        /// The field's text.
        text: String,
        /// Why it is not a number.
        error: std::num::ParseFloatError,
    },
    /// A radius that is not positive.
    #[error("radius `{radius}` must be positive")]
    Radius {
        /// The radius.
        radius: f64,
    },
}

/// Parses the sphere table: blank lines and `#` comments skipped, the header
/// `link,x,y,z,radius`, then one sphere per row, rows grouped by link in increasing order;
/// exactly [`ARM_SPHERE_COUNT`] of them.
fn parse_table(text: &str) -> Result<[Sphere; ARM_SPHERE_COUNT], SpheresError> {
    let mut rows = text
        .lines()
        .enumerate()
        .map(|(i, l)| (i + 1, l.trim()))
        .filter(|(_, l)| !l.is_empty() && !l.starts_with('#'));
    match rows.next() {
        Some((_, "link,x,y,z,radius")) => {}
        Some((n, l)) => {
            return Err(SpheresError::Header {
                line: n,
                found: l.to_string(),
            })
        }
        None => return Err(SpheresError::NoHeader),
    }
    let mut spheres = Vec::with_capacity(ARM_SPHERE_COUNT);
    for (n, l) in rows {
        let s = parse_row(l).map_err(|error| SpheresError::Row { line: n, error })?;
        if spheres.last().is_some_and(|p: &Sphere| p.link > s.link) {
            return Err(SpheresError::Ungrouped {
                line: n,
                link: s.link,
                after: spheres.last().map_or(0, |p: &Sphere| p.link),
            });
        }
        spheres.push(s);
    }
    let found = spheres.len();
    spheres
        .try_into()
        .map_err(|_| SpheresError::Count { found })
}

/// One row `link,x,y,z,radius`: a link index below [`BODIES`], a finite centre and a finite
/// positive radius.
fn parse_row(line: &str) -> Result<Sphere, RowError> {
    let fields: Vec<&str> = line.split(',').map(str::trim).collect();
    let [link, x, y, z, radius] = fields[..] else {
        return Err(RowError::Fields {
            found: fields.len(),
        });
    };
    let link: usize = link.parse().map_err(|error| RowError::Link {
        text: link.to_string(),
        error,
    })?;
    if link >= BODIES {
        return Err(RowError::LinkRange { link });
    }
    let number = |field: &'static str, s: &str| match s.parse::<f64>() {
        Ok(v) if v.is_finite() => Ok(v),
        Ok(_) => Err(RowError::NotFinite {
            field,
            text: s.to_string(),
        }),
        Err(error) => Err(RowError::Number {
            field,
            text: s.to_string(),
            error,
        }),
    };
    let center = [number("x", x)?, number("y", y)?, number("z", z)?];
    let radius = number("radius", radius)?;
    if radius <= 0.0 {
        return Err(RowError::Radius { radius });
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

    /// FNV-1a (64-bit) over every sphere's link (as a `u64`) and the bits of its x, y, z and
    /// radius, little-endian, in table order.
    fn checksum(spheres: &[Sphere]) -> u64 {
        let mut h = crate::util::Fnv1a::new();
        for s in spheres {
            let [x, y, z] = s.center.map(f64::to_bits);
            for w in [s.link as u64, x, y, z, s.radius.to_bits()] {
                h.write(&w.to_le_bytes());
            }
        }
        h.finish()
    }

    /// `spheres.csv` parses to exactly the constants it replaced, every number bit for bit: the
    /// checksum below was computed from the old `ARM_SPHERES` constant (written in Rust) before
    /// it was removed, and the per-link counts are those of the fit's report.
    #[test]
    fn parsed_table_equals_old_constants() {
        let parsed = parse_table(SPHERES_CSV).unwrap();
        assert_eq!(checksum(&parsed), 0x6c4f_64bd_bc22_e730);
        let mut per_link = [0usize; BODIES];
        for s in parsed.iter() {
            per_link[s.link] += 1;
        }
        assert_eq!(per_link, [5, 8, 8, 8, 8, 10, 8, 6, 10]);
        let (first, last) = (parsed[0], parsed[ARM_SPHERE_COUNT - 1]);
        assert_eq!(
            first,
            Sphere {
                link: 0,
                center: [-0.0983, -0.0447, 0.0322],
                radius: 0.0877,
            }
        );
        assert_eq!(
            last,
            Sphere {
                link: 8,
                center: [0.0000, 0.0250, 0.0953],
                radius: 0.0397,
            }
        );
        assert_eq!(*ARM_SPHERES, parsed);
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
            assert!(
                matches!(e, SpheresError::Row { line: 3, .. }),
                "{row}: {e:?}"
            );
            assert!(e.to_string().contains(needle), "{row}: {e}");
        }
        let e = parse_table(&format!("{header}9,0,0,0,0.1\n")).unwrap_err();
        assert!(matches!(
            e,
            SpheresError::Row {
                error: RowError::LinkRange { link: 9 },
                ..
            }
        ));
        let e = parse_table(&format!("{header}0,0,0,NaN,0.1\n")).unwrap_err();
        assert!(matches!(
            e,
            SpheresError::Row {
                error: RowError::NotFinite { field: "z", .. },
                ..
            }
        ));
        let e = parse_table("0,0,0,0,0.1\n").unwrap_err();
        assert!(matches!(e, SpheresError::Header { line: 1, .. }));
        assert!(e.to_string().contains("expected the header"), "{e}");
        let e = parse_table(&format!("{header}1,0,0,0,0.1\n0,0,0,0,0.1\n")).unwrap_err();
        assert!(matches!(
            e,
            SpheresError::Ungrouped {
                line: 4,
                link: 0,
                after: 1
            }
        ));
        assert!(e.to_string().contains("line 4: link 0 after link 1"), "{e}");
        let e = parse_table(&format!("{header}0,0,0,0,0.1\n")).unwrap_err();
        assert_eq!(e, SpheresError::Count { found: 1 });
        assert!(e.to_string().contains("1 spheres, expected 71"), "{e}");
    }
}
