//! Scenes: obstacles in the robot base frame (metres, radians), as JSON or built in code.
//!
//! ```json
//! {"obstacles": [
//!   {"type": "box", "size": [0.5, 1.0, 0.02], "xyz": [0.7, 0.0, 0.5], "rpy": [0, 0, 0]},
//!   {"type": "cylinder", "radius": 0.02, "height": 1.0, "xyz": [0.45, 0.5, 0.5], "rpy": [0, 0, 0]},
//!   {"type": "sphere", "radius": 0.1, "xyz": [0.5, -0.3, 0.8]}
//! ]}
//! ```
//!
//! `rpy` is roll-pitch-yaw as URDF defines it (`R = Rz(yaw) Ry(pitch) Rx(roll)`); a cylinder's
//! axis is its local z (as in URDF); `name` is optional and shows up in collision reports.
//! Queries are exact signed distances from spheres (the arm's model) to each primitive,
//! cross-checked against parry3d in the tests.

use glam::{DAffine3, DMat3, DVec3};
use serde::{Deserialize, Serialize};

/// One obstacle, as written in a scene file.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(tag = "type", rename_all = "lowercase", deny_unknown_fields)]
pub enum Obstacle {
    /// An oriented box of full edge lengths `size`.
    Box {
        /// Full edge lengths x, y, z.
        size: [f64; 3],
        /// Centre.
        xyz: [f64; 3],
        /// Orientation (roll, pitch, yaw).
        #[serde(default)]
        rpy: [f64; 3],
        /// Optional name for reports.
        #[serde(default, skip_serializing_if = "Option::is_none")]
        name: Option<String>,
    },
    /// A cylinder along its local z, centred at `xyz`.
    Cylinder {
        /// Radius.
        radius: f64,
        /// Full height.
        height: f64,
        /// Centre.
        xyz: [f64; 3],
        /// Orientation (roll, pitch, yaw).
        #[serde(default)]
        rpy: [f64; 3],
        /// Optional name for reports.
        #[serde(default, skip_serializing_if = "Option::is_none")]
        name: Option<String>,
    },
    /// A sphere.
    Sphere {
        /// Radius.
        radius: f64,
        /// Centre.
        xyz: [f64; 3],
        /// Optional name for reports.
        #[serde(default, skip_serializing_if = "Option::is_none")]
        name: Option<String>,
    },
}

/// A scene file.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Scene {
    /// The obstacles.
    pub obstacles: Vec<Obstacle>,
}

/// Why a scene was rejected.
#[derive(Debug, thiserror::Error, Clone, PartialEq)]
pub enum SceneError {
    /// The JSON does not parse or has an unknown type or field.
    #[error("malformed scene: {0}")]
    Parse(String),
    /// A field has a bad value.
    #[error("obstacle {index} ({kind}): `{field}` {reason}")]
    BadField {
        /// Index of the obstacle in the list.
        index: usize,
        /// Its type.
        kind: &'static str,
        /// The field (with the component, e.g. `size[1]`).
        field: String,
        /// What is wrong.
        reason: String,
    },
}

/// Euler roll-pitch-yaw to a rotation, URDF convention.
pub fn rpy_to_mat(rpy: [f64; 3]) -> DMat3 {
    DMat3::from_rotation_z(rpy[2]) * DMat3::from_rotation_y(rpy[1]) * DMat3::from_rotation_x(rpy[0])
}

impl Obstacle {
    /// The type name.
    pub fn kind(&self) -> &'static str {
        match self {
            Obstacle::Box { .. } => "box",
            Obstacle::Cylinder { .. } => "cylinder",
            Obstacle::Sphere { .. } => "sphere",
        }
    }
    /// The optional name.
    pub fn name(&self) -> Option<&str> {
        match self {
            Obstacle::Box { name, .. }
            | Obstacle::Cylinder { name, .. }
            | Obstacle::Sphere { name, .. } => name.as_deref(),
        }
    }
    /// Centre.
    pub fn xyz(&self) -> [f64; 3] {
        match self {
            Obstacle::Box { xyz, .. }
            | Obstacle::Cylinder { xyz, .. }
            | Obstacle::Sphere { xyz, .. } => *xyz,
        }
    }
    /// Orientation (zero for spheres).
    pub fn rpy(&self) -> [f64; 3] {
        match self {
            Obstacle::Box { rpy, .. } | Obstacle::Cylinder { rpy, .. } => *rpy,
            Obstacle::Sphere { .. } => [0.0; 3],
        }
    }
    /// Pose in the base frame.
    pub fn pose(&self) -> DAffine3 {
        DAffine3::from_mat3_translation(rpy_to_mat(self.rpy()), DVec3::from_array(self.xyz()))
    }

    fn validate(&self, index: usize) -> Result<(), SceneError> {
        let kind = self.kind();
        let bad = |field: String, reason: String| {
            Err(SceneError::BadField {
                index,
                kind,
                field,
                reason,
            })
        };
        let positive = |field: &str, v: f64| {
            if v.is_finite() && v > 0.0 {
                Ok(())
            } else {
                bad(
                    field.to_string(),
                    format!("must be positive and finite, got {v}"),
                )
            }
        };
        for (i, v) in self.xyz().iter().enumerate() {
            if !v.is_finite() {
                return bad(format!("xyz[{i}]"), format!("must be finite, got {v}"));
            }
        }
        for (i, v) in self.rpy().iter().enumerate() {
            if !v.is_finite() {
                return bad(format!("rpy[{i}]"), format!("must be finite, got {v}"));
            }
        }
        match self {
            Obstacle::Box { size, .. } => {
                for (i, v) in size.iter().enumerate() {
                    positive(&format!("size[{i}]"), *v)?;
                }
                Ok(())
            }
            Obstacle::Cylinder { radius, height, .. } => {
                positive("radius", *radius)?;
                positive("height", *height)
            }
            Obstacle::Sphere { radius, .. } => positive("radius", *radius),
        }
    }
}

impl Scene {
    /// Parses and validates a scene from JSON.
    pub fn from_json(text: &str) -> Result<Scene, SceneError> {
        let scene: Scene =
            serde_json::from_str(text).map_err(|e| SceneError::Parse(e.to_string()))?;
        scene.validate()?;
        Ok(scene)
    }
    /// Reads, parses and validates a scene file.
    pub fn from_file(path: &std::path::Path) -> Result<Scene, SceneError> {
        let text = std::fs::read_to_string(path)
            .map_err(|e| SceneError::Parse(format!("cannot read {}: {e}", path.display())))?;
        Scene::from_json(&text)
    }
    /// The scene as JSON.
    pub fn to_json(&self) -> String {
        serde_json::to_string_pretty(self).expect("scenes serialise")
    }
    /// Checks every obstacle's fields (positive finite sizes, finite poses).
    pub fn validate(&self) -> Result<(), SceneError> {
        self.obstacles
            .iter()
            .enumerate()
            .try_for_each(|(i, o)| o.validate(i))
    }
}

/// An obstacle prepared for queries: its inverse pose and dimensions.
#[derive(Clone, Debug)]
pub(crate) struct Prepared {
    inv: DAffine3,
    shape: PreparedShape,
}

#[derive(Clone, Copy, Debug)]
enum PreparedShape {
    Box { half: DVec3 },
    Cylinder { radius: f64, half_height: f64 },
    Sphere { radius: f64 },
}

impl Prepared {
    pub fn new(o: &Obstacle) -> Prepared {
        let pose = o.pose();
        let shape = match o {
            Obstacle::Box { size, .. } => PreparedShape::Box {
                half: DVec3::from_array(*size) * 0.5,
            },
            Obstacle::Cylinder { radius, height, .. } => PreparedShape::Cylinder {
                radius: *radius,
                half_height: height * 0.5,
            },
            Obstacle::Sphere { radius, .. } => PreparedShape::Sphere { radius: *radius },
        };
        Prepared {
            inv: pose.inverse(),
            shape,
        }
    }

    /// Signed distance from point `p` (base frame) to the obstacle's surface (negative inside).
    #[inline]
    pub fn signed_distance(&self, p: DVec3) -> f64 {
        let l = self.inv.transform_point3(p);
        match self.shape {
            PreparedShape::Box { half } => {
                let q = l.abs() - half;
                q.max(DVec3::ZERO).length() + q.max_element().min(0.0)
            }
            PreparedShape::Cylinder {
                radius,
                half_height,
            } => {
                let dr = (l.x * l.x + l.y * l.y).sqrt() - radius;
                let dz = l.z.abs() - half_height;
                let outside = (dr.max(0.0).powi(2) + dz.max(0.0).powi(2)).sqrt();
                outside + dr.max(dz).min(0.0)
            }
            PreparedShape::Sphere { radius } => l.length() - radius,
        }
    }
}
