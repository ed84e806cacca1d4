//! The agent's camera: the one the renderer draws through and the trial clock's view test uses.

use glam::Vec3;
use serde::{Deserialize, Serialize};

/// Heading conventions shared by physics, rules and renderer (right-handed, +y up):
/// yaw 0 faces +x, positive yaw turns right (towards +z), like a positive Unity y-rotation.
pub fn forward(yaw: f32) -> Vec3 {
    Vec3::new(yaw.cos(), 0.0, yaw.sin())
}

/// The agent's right-hand direction at `yaw` (see [`forward`]).
pub fn right(yaw: f32) -> Vec3 {
    Vec3::new(-yaw.sin(), 0.0, yaw.cos())
}

/// The first-person camera of every arena.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct CameraConfig {
    /// Observation width in pixels. Default 155.
    pub width: u32,
    /// Observation height in pixels. Default 86.
    pub height: u32,
    /// Vertical field of view in degrees. Default 32.8.
    pub vertical_fov_deg: f32,
    /// Near clipping distance. Default 0.3.
    pub near: f32,
    /// Far clipping distance. Default 3000.
    pub far: f32,
    /// Height of the eye above the ground under the agent. Default 0.5.
    pub eye_height: f32,
}

impl Default for CameraConfig {
    fn default() -> Self {
        Self {
            width: 155,
            height: 86,
            vertical_fov_deg: 32.8,
            near: 0.3,
            far: 3000.0,
            eye_height: 0.5,
        }
    }
}

impl CameraConfig {
    /// Width over height.
    pub fn aspect(&self) -> f32 {
        self.width as f32 / self.height as f32
    }

    /// Half the horizontal field of view, in radians.
    pub fn half_horizontal_fov(&self) -> f32 {
        ((self.vertical_fov_deg.to_radians() * 0.5).tan() * self.aspect()).atan()
    }

    /// Whether a sphere overlaps the view frustum of a camera at `eye` looking along `yaw`
    /// (level, no pitch or roll). Occlusion is not considered, like Unity's frustum-plane test.
    pub fn sees_sphere(&self, eye: Vec3, yaw: f32, centre: Vec3, radius: f32) -> bool {
        let rel = centre - eye;
        let depth = rel.dot(forward(yaw));
        if depth < self.near - radius || depth > self.far + radius {
            return false;
        }
        let side = rel.dot(right(yaw)).abs();
        let up = rel.y.abs();
        let (sin_h, cos_h) = self.half_horizontal_fov().sin_cos();
        let (sin_v, cos_v) = (self.vertical_fov_deg.to_radians() * 0.5).sin_cos();
        // Signed distance of the centre outside each side plane through the eye.
        side * cos_h - depth * sin_h <= radius && up * cos_v - depth * sin_v <= radius
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn conventions_are_right_handed() {
        assert!((forward(0.0) - Vec3::X).length() < 1e-6);
        assert!((right(0.0) - Vec3::Z).length() < 1e-6);
        assert!((forward(std::f32::consts::FRAC_PI_2) - Vec3::Z).length() < 1e-6);
        assert!((forward(0.3).cross(Vec3::Y) - right(0.3)).length() < 1e-6);
    }

    #[test]
    fn frustum_sees_ahead_not_behind_or_far_aside() {
        let cam = CameraConfig::default();
        let eye = Vec3::new(0.0, 0.5, 0.0);
        assert!(cam.sees_sphere(eye, 0.0, Vec3::new(5.0, 0.5, 0.0), 0.3));
        assert!(!cam.sees_sphere(eye, std::f32::consts::PI, Vec3::new(5.0, 0.5, 0.0), 0.3));
        // 28 degrees is the horizontal half-angle: 45 degrees aside is out, 20 is in.
        let at = |deg: f32| Vec3::new(deg.to_radians().cos(), 0.0, deg.to_radians().sin()) * 5.0;
        assert!(cam.sees_sphere(eye, 0.0, at(20.0) + eye, 0.05));
        assert!(!cam.sees_sphere(eye, 0.0, at(45.0) + eye, 0.05));
        // Closer than the near plane by more than the radius: not seen.
        assert!(!cam.sees_sphere(eye, 0.0, Vec3::new(0.1, 0.5, 0.0), 0.1));
    }
}
