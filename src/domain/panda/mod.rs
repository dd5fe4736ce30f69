//! Panda-Shelf: the 7-DoF Franka Panda moving its TCP into a shelf, collision-free.

pub mod collision;
pub mod kinematics;
pub mod scene;
pub mod spheres;
