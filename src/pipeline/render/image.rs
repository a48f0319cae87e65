//! Image buffers and their encodings: linear float EXR (the `exr` crate) and 8-bit sRGB PNG
//! (the `image` crate) with an exposure factor or automatic exposure.

use std::io::Cursor;

/// A linear RGB image, radiance W/sr/m^2 per channel, row-major from the top-left pixel.
#[derive(Debug, Clone, PartialEq)]
pub struct Image {
    /// Width, pixels.
    pub width: u32,
    /// Height, pixels.
    pub height: u32,
    /// `width * height` RGB triples.
    pub pixels: Vec<[f32; 3]>,
}

/// Why an image could not be encoded or decoded.
#[derive(Debug, thiserror::Error)]
pub enum ImageError {
    /// The EXR codec failed.
    #[error("EXR: {0}")]
    Exr(String),
    /// The PNG codec failed.
    #[error("PNG: {0}")]
    Png(String),
}

impl Image {
    /// A black image.
    pub fn new(width: u32, height: u32) -> Image {
        Image {
            width,
            height,
            pixels: vec![[0.0; 3]; width as usize * height as usize],
        }
    }

    /// Mean of every channel.
    pub fn mean(&self) -> [f64; 3] {
        let mut m = [0.0; 3];
        for p in &self.pixels {
            for c in 0..3 {
                m[c] += p[c] as f64;
            }
        }
        let n = self.pixels.len().max(1) as f64;
        m.map(|x| x / n)
    }

    /// Linear float EXR bytes (ZIP-compressed scanlines).
    ///
    /// # Errors
    /// [`ImageError::Exr`] from the codec.
    pub fn to_exr(&self) -> Result<Vec<u8>, ImageError> {
        use exr::prelude::*;
        let w = self.width as usize;
        let px = &self.pixels;
        let channels = SpecificChannels::rgb(|Vec2(x, y): Vec2<usize>| {
            let p = px[y * w + x];
            (p[0], p[1], p[2])
        });
        let img = exr::image::Image::from_encoded_channels(
            (w, self.height as usize),
            Encoding::SMALL_LOSSLESS,
            channels,
        );
        let mut buf = Cursor::new(Vec::new());
        img.write()
            .to_buffered(&mut buf)
            .map_err(|e| ImageError::Exr(e.to_string()))?;
        Ok(buf.into_inner())
    }

    /// Decodes an RGB EXR (the first valid layer).
    ///
    /// # Errors
    /// [`ImageError::Exr`] for unreadable data.
    pub fn from_exr(bytes: &[u8]) -> Result<Image, ImageError> {
        use exr::prelude::*;
        let img = read()
            .no_deep_data()
            .largest_resolution_level()
            .rgb_channels(
                |res: Vec2<usize>, _| (res.width(), vec![[0f32; 3]; res.width() * res.height()]),
                |(w, px): &mut (usize, Vec<[f32; 3]>),
                 p: Vec2<usize>,
                 (r, g, b): (f32, f32, f32)| {
                    px[p.y() * *w + p.x()] = [r, g, b];
                },
            )
            .first_valid_layer()
            .all_attributes()
            .from_buffered(Cursor::new(bytes))
            .map_err(|e| ImageError::Exr(e.to_string()))?;
        let size = img.layer_data.size;
        Ok(Self {
            width: size.width() as u32,
            height: size.height() as u32,
            pixels: img.layer_data.channel_data.pixels.1,
        })
    }

    /// The exposure that maps the 99th percentile of pixel luminance to 1 (automatic
    /// exposure); 1 for a black image.
    pub fn auto_exposure(&self) -> f64 {
        let mut lum: Vec<f64> = self
            .pixels
            .iter()
            .map(|p| {
                crate::scene::colour::rgb_luminance(glam::DVec3::new(
                    p[0] as f64,
                    p[1] as f64,
                    p[2] as f64,
                ))
            })
            .filter(|l| l.is_finite() && *l > 0.0)
            .collect();
        if lum.is_empty() {
            return 1.0;
        }
        lum.sort_by(f64::total_cmp);
        let p99 = lum[((lum.len() - 1) as f64 * 0.99) as usize];
        // Guard: p99 > 0 by the filter above.
        1.0 / p99
    }

    /// 8-bit sRGB PNG bytes of the image times `exposure`.
    ///
    /// # Errors
    /// [`ImageError::Png`] from the codec.
    pub fn to_png(&self, exposure: f64) -> Result<Vec<u8>, ImageError> {
        use image::codecs::png::{CompressionType, FilterType, PngEncoder};
        use image::{ExtendedColorType, ImageEncoder};
        let rgb8: Vec<u8> = self
            .pixels
            .iter()
            .flat_map(|p| p.map(|c| srgb8(c as f64 * exposure)))
            .collect();
        let mut out = Vec::new();
        PngEncoder::new_with_quality(&mut out, CompressionType::Fast, FilterType::Adaptive)
            .write_image(&rgb8, self.width, self.height, ExtendedColorType::Rgb8)
            .map_err(|e| ImageError::Png(e.to_string()))?;
        Ok(out)
    }
}

/// Linear value to an 8-bit sRGB code (IEC 61966-2-1 transfer), clamped; NaN maps to 0.
pub fn srgb8(x: f64) -> u8 {
    let x = if x.is_nan() { 0.0 } else { x.clamp(0.0, 1.0) };
    let s = if x <= 0.003_130_8 {
        12.92 * x
    } else {
        1.055 * x.powf(1.0 / 2.4) - 0.055
    };
    (s * 255.0 + 0.5) as u8
}

/// Relative RMSE of `a` against reference `r`: sqrt(mean((a - r)^2)) / mean(r) over all
/// channels (the metric of `../shared/refs/README.md`). `None` when sizes differ or the
/// reference is black.
pub fn relative_rmse(a: &Image, r: &Image) -> Option<f64> {
    if a.width != r.width || a.height != r.height {
        return None;
    }
    let (mut se, mut sum) = (0.0, 0.0);
    for (p, q) in a.pixels.iter().zip(&r.pixels) {
        for c in 0..3 {
            let d = p[c] as f64 - q[c] as f64;
            se += d * d;
            sum += q[c] as f64;
        }
    }
    let n = (a.pixels.len() * 3) as f64;
    let mean = sum / n;
    // Guard: a black reference has no relative error.
    (mean > 0.0).then(|| (se / n).sqrt() / mean)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn exr_round_trips_exactly_and_png_decodes() {
        let mut img = Image::new(7, 5);
        for (i, p) in img.pixels.iter_mut().enumerate() {
            *p = [i as f32 * 0.1, 1e-6 * i as f32, 100.0];
        }
        let back = Image::from_exr(&img.to_exr().unwrap()).unwrap();
        assert_eq!(back, img);
        let png = img.to_png(0.01).unwrap();
        let dec = image::load_from_memory_with_format(&png, image::ImageFormat::Png)
            .unwrap()
            .to_rgb8();
        assert_eq!(dec.dimensions(), (7, 5));
        assert_eq!(dec.get_pixel(0, 0)[2], 255);
        assert_eq!(relative_rmse(&img, &back), Some(0.0));
    }

    #[test]
    fn srgb_transfer_edges() {
        assert_eq!(srgb8(0.0), 0);
        assert_eq!(srgb8(1.0), 255);
        assert_eq!(srgb8(f64::NAN), 0);
        assert_eq!(srgb8(-3.0), 0);
        assert_eq!(srgb8(f64::INFINITY), 255);
        assert_eq!(srgb8(0.5), 188);
    }
}
