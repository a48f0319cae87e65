//! The pinhole camera: primary rays for pixel positions.

use glam::{DVec2, DVec3};

use crate::scene::Camera;

/// A camera prepared for ray generation: an orthonormal basis and the image-plane scale.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PinholeCamera {
    eye: DVec3,
    forward: DVec3,
    right: DVec3,
    up: DVec3,
    /// tan(fov/2): half the image plane's height at distance 1.
    tan_half: f64,
    /// Half the image plane's width at distance 1: `tan_half * width / height`.
    half_width: f64,
    /// Image-plane units per pixel at distance 1 (square pixels: `2 tan_half / height`),
    /// computed once rather than divided out for every ray.
    per_pixel: f64,
    width: u32,
    height: u32,
}

/// The primary rays of a [`PinholeCamera`]: the ray through pixel position `p` leaves `eye`
/// along the unnormalised direction `d(p) = d0 + p.x dx + p.y dy` (the direction
/// [`PinholeCamera::ray`] normalises). `dx` and `dy` are perpendicular to the unit view axis
/// `forward` and `d(p) . forward = 1`, so the depth along the view axis of `eye + t d(p)` is
/// `t`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RayPlane {
    /// The eye (world, m).
    pub eye: DVec3,
    /// The unit view axis.
    pub forward: DVec3,
    /// Direction through pixel position (0, 0).
    pub d0: DVec3,
    /// Change of the direction per pixel to the right.
    pub dx: DVec3,
    /// Change of the direction per pixel down.
    pub dy: DVec3,
}

impl PinholeCamera {
    /// Prepares `camera`. Right-handed: the image's right is forward x up, so in the Cornell
    /// box seen from (278, 273, -800) the red wall at x = 556 is on the left.
    ///
    /// # Errors
    /// [`Camera::validate`]'s message.
    pub fn new(camera: &Camera) -> Result<PinholeCamera, String> {
        camera.validate()?;
        let forward = (camera.look - camera.eye).normalize();
        let tan_half = (camera.fov_deg.to_radians() * 0.5).tan();
        let right = forward.cross(camera.up).normalize();
        let up = right.cross(forward);
        Ok(PinholeCamera {
            eye: camera.eye,
            forward,
            right,
            up,
            tan_half,
            // Guard: validate() rejects a zero height.
            half_width: tan_half * camera.width as f64 / camera.height as f64,
            per_pixel: 2.0 * tan_half / camera.height as f64,
            width: camera.width,
            height: camera.height,
        })
    }

    /// The eye (world, m).
    pub fn eye(&self) -> DVec3 {
        self.eye
    }

    /// Image width, pixels.
    pub fn width(&self) -> u32 {
        self.width
    }
    /// Image height, pixels.
    pub fn height(&self) -> u32 {
        self.height
    }

    /// The primary rays as an affine map of the pixel position (see [`RayPlane`]).
    pub fn ray_plane(&self) -> RayPlane {
        RayPlane {
            eye: self.eye,
            forward: self.forward,
            d0: self.forward - self.right * self.half_width + self.up * self.tan_half,
            dx: self.right * self.per_pixel,
            dy: -self.up * self.per_pixel,
        }
    }

    /// The primary ray (origin, unit direction) through image position `p` in pixels:
    /// (0, 0) is the top-left corner of the top-left pixel, (width, height) the bottom-right
    /// corner of the last pixel.
    pub fn ray(&self, p: DVec2) -> (DVec3, DVec3) {
        let sx = p.x * self.per_pixel - self.half_width;
        let sy = self.tan_half - p.y * self.per_pixel;
        let d = self.forward + self.right * sx + self.up * sy;
        (self.eye, d.normalize())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn cornell_camera_puts_positive_x_on_the_left_and_y_up() {
        let cam = PinholeCamera::new(&Camera {
            eye: DVec3::new(278.0, 273.0, -800.0),
            look: DVec3::new(278.0, 273.0, 0.0),
            up: DVec3::Y,
            fov_deg: 39.3077,
            width: 256,
            height: 256,
        })
        .unwrap();
        let (_, centre) = cam.ray(DVec2::new(128.0, 128.0));
        assert!((centre - DVec3::Z).length() < 1e-12);
        let (_, left) = cam.ray(DVec2::new(0.0, 128.0));
        assert!(left.x > 0.0, "the left edge looks toward +x: {left}");
        let (_, top) = cam.ray(DVec2::new(128.0, 0.0));
        assert!(top.y > 0.0);
        // The vertical field of view spans the image height.
        let (_, bottom) = cam.ray(DVec2::new(128.0, 256.0));
        let angle = top.dot(bottom).acos().to_degrees();
        assert!((angle - 39.3077).abs() < 1e-9, "{angle}");
    }
}
