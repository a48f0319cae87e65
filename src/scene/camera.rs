//! Pinhole cameras stored with a scene.

use glam::DVec3;
use serde::{Deserialize, Serialize};

/// A pinhole camera: eye, look-at point, up vector, vertical field of view, image size.
/// Pixel (0,0) is top left; the image's right is forward x up (right-handed).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Camera {
    /// Eye position, metres.
    pub eye: DVec3,
    /// Point looked at, metres.
    pub look: DVec3,
    /// Up direction (need not be unit or orthogonal to the view direction).
    #[serde(default = "default_up")]
    pub up: DVec3,
    /// Vertical field of view, degrees, in (0, 180).
    #[serde(default = "default_fov")]
    pub fov_deg: f64,
    /// Image width, pixels.
    #[serde(default = "default_size")]
    pub width: u32,
    /// Image height, pixels.
    #[serde(default = "default_size")]
    pub height: u32,
}

fn default_up() -> DVec3 {
    DVec3::Y
}
fn default_fov() -> f64 {
    40.0
}
fn default_size() -> u32 {
    256
}

/// Largest image side accepted, pixels.
pub const MAX_IMAGE_SIDE: u32 = 16384;

/// Largest magnitude of a camera coordinate (eye, look, up), metres: the scenes' own range
/// ([`super::MAX_COORDINATE`]), so that `look - eye` and its length cannot overflow `f64`.
pub const MAX_CAMERA_COORDINATE: f64 = super::MAX_COORDINATE;

/// A camera with the name a scene file gave it.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct NamedCamera {
    /// The camera's name, unique within the scene.
    pub name: String,
    /// The camera itself.
    #[serde(flatten)]
    pub camera: Camera,
}

impl Camera {
    /// Checks that the camera can form an image.
    ///
    /// # Errors
    /// A message naming the field: non-finite vectors, eye equal to look, up parallel to the
    /// view direction, field of view outside (0, 180), zero or oversized image.
    pub fn validate(&self) -> Result<(), String> {
        for (field, v) in [("eye", self.eye), ("look", self.look), ("up", self.up)] {
            if !v.is_finite() {
                return Err(format!("camera field {field} is not finite"));
            }
            // Checked before any difference or length: 1e308 would overflow them and read
            // as "eye and look coincide".
            if v.abs().max_element() > MAX_CAMERA_COORDINATE {
                return Err(format!(
                    "camera field {field} = {v} overflows: coordinates must lie within \
                     +-{MAX_CAMERA_COORDINATE:e} m"
                ));
            }
        }
        let forward = self.look - self.eye;
        // Guard: the view direction is normalised, so it must have a length.
        if forward.length() <= 1e-12 * self.eye.length().max(1.0) {
            return Err("camera fields eye and look coincide".into());
        }
        if forward.normalize().cross(self.up).length() <= 1e-9 * self.up.length().max(1e-300) {
            return Err("camera field up is zero or parallel to the view direction".into());
        }
        if !(self.fov_deg > 0.0 && self.fov_deg < 180.0) {
            return Err(format!(
                "camera field fov_deg = {} must be in (0, 180)",
                self.fov_deg
            ));
        }
        if self.width == 0 || self.height == 0 {
            return Err("camera width and height must be at least 1".into());
        }
        if self.width > MAX_IMAGE_SIDE || self.height > MAX_IMAGE_SIDE {
            return Err(format!(
                "camera image {}x{} exceeds {MAX_IMAGE_SIDE} pixels a side",
                self.width, self.height
            ));
        }
        Ok(())
    }
}
