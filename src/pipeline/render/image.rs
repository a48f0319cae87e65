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

/// How an EXR's pixel data is compressed. Rendered radiance is float noise in its low
/// mantissa bits, so no lossless scheme saves much, and the slow ones cost as much as the
/// render. Measured on a 512x512 Cornell render at 1 spp (`examples` A/B, 2026-12-13,
/// medians of 5): none 2.4 ms and 12.0 bytes per pixel, RLE 7.9 ms and 11.4, PIZ 41 ms and
/// 8.9, ZIP 53 ms and 10.8.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum ExrCompression {
    /// Uncompressed scanlines: the fastest, what an HTTP response uses unless asked.
    #[default]
    None,
    /// Run-length encoded scanlines.
    Rle,
    /// ZIP (deflate) blocks of 16 scanlines: what files get.
    Zip,
    /// PIZ (wavelet and Huffman) tiles of 256x256: the smallest.
    Piz,
}

impl ExrCompression {
    /// Every choice with its name, as the API and the CLI spell it.
    pub const ALL: [(&'static str, ExrCompression); 4] = [
        ("none", ExrCompression::None),
        ("rle", ExrCompression::Rle),
        ("zip", ExrCompression::Zip),
        ("piz", ExrCompression::Piz),
    ];

    /// The choice named `name` (`none`, `rle`, `zip` or `piz`).
    pub fn from_name(name: &str) -> Option<ExrCompression> {
        Self::ALL.iter().find(|(n, _)| *n == name).map(|&(_, c)| c)
    }

    fn encoding(self) -> exr::image::Encoding {
        use exr::prelude::*;
        match self {
            ExrCompression::None => Encoding::UNCOMPRESSED,
            ExrCompression::Rle => Encoding {
                compression: Compression::RLE,
                blocks: Blocks::ScanLines,
                line_order: LineOrder::Increasing,
            },
            ExrCompression::Zip => Encoding::SMALL_LOSSLESS,
            ExrCompression::Piz => Encoding::SMALL_FAST_LOSSLESS,
        }
    }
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

    /// Linear float EXR bytes, ZIP-compressed scanlines ([`ExrCompression::Zip`]): the
    /// smallest of the lossless choices that every EXR reader takes, for files.
    ///
    /// # Errors
    /// [`ImageError::Exr`] from the codec.
    pub fn to_exr(&self) -> Result<Vec<u8>, ImageError> {
        self.to_exr_with(ExrCompression::Zip)
    }

    /// Linear float EXR bytes with `compression` (every choice is lossless: the pixels
    /// decode bit for bit).
    ///
    /// # Errors
    /// [`ImageError::Exr`] from the codec.
    pub fn to_exr_with(&self, compression: ExrCompression) -> Result<Vec<u8>, ImageError> {
        use exr::prelude::*;
        let w = self.width as usize;
        let px = &self.pixels;
        let channels = SpecificChannels::rgb(|Vec2(x, y): Vec2<usize>| {
            let p = px[y * w + x];
            (p[0], p[1], p[2])
        });
        let img = exr::image::Image::from_encoded_channels(
            (w, self.height as usize),
            compression.encoding(),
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
    /// exposure); 1 for a black image. The percentile is exact (the k-th smallest of the
    /// positive finite luminances), found by a radix select: a histogram of the values'
    /// top bits (for a positive float the bit pattern grows with the value, so the buckets
    /// are in order), then a selection among the few values of the bucket that holds the
    /// k-th (a selection among all of them was a third of this function's time).
    pub fn auto_exposure(&self) -> f64 {
        let y = crate::scene::colour::nominal_crt_rgb_to_xyz().row(1);
        let luminance =
            |p: &[f32; 3]| y.dot(glam::DVec3::new(p[0] as f64, p[1] as f64, p[2] as f64));
        // Buckets by the luminance rounded to f32, its bits above the lowest 19 (exponent
        // and 4 mantissa bits; rounding is monotone, so the buckets are ordered as the
        // values): 4096 counts, 16 kB, which stay in the first-level cache. Each pixel's
        // bucket is kept (4 bytes; the luminances themselves were 8 and were read back in
        // full), and only the pixels of the one bucket that holds the percentile have
        // their luminance computed again.
        let mut hist = [0u32; AUTO_EXPOSURE_BUCKETS];
        let mut buckets = Vec::with_capacity(self.pixels.len());
        let mut counted = 0usize;
        // Only positive finite luminances count (a finite f64 beyond f32's range rounds
        // to infinity, the top bucket); the others get a bucket no count has.
        for p in &self.pixels {
            let l = luminance(p);
            let b = if l.is_finite() && l > 0.0 {
                let b = ((l as f32).to_bits() >> AUTO_EXPOSURE_SHIFT) as usize;
                hist[b] += 1;
                counted += 1;
                b as u32
            } else {
                u32::MAX
            };
            buckets.push(b);
        }
        if counted == 0 {
            return 1.0;
        }
        let k = ((counted - 1) as f64 * 0.99) as usize;
        // The bucket that holds the k-th smallest, and how many lie below it. Ends within
        // the histogram: its counts sum to more than k.
        let (mut below, mut b) = (0usize, 0usize);
        while below + hist[b] as usize <= k {
            below += hist[b] as usize;
            b += 1;
        }
        let mut inside: Vec<f64> = Vec::with_capacity(hist[b] as usize);
        for (p, &pb) in self.pixels.iter().zip(&buckets) {
            if pb as usize == b {
                inside.push(luminance(p));
            }
        }
        let p99 = *inside.select_nth_unstable_by(k - below, f64::total_cmp).1;
        // Guard: p99 > 0 by the filter above.
        1.0 / p99
    }

    /// 8-bit sRGB PNG bytes of the image times `exposure`.
    ///
    /// # Errors
    /// [`ImageError::Png`] from the codec.
    pub fn to_png(&self, exposure: f64) -> Result<Vec<u8>, ImageError> {
        use image::codecs::png::{CompressionType, PngEncoder};
        use image::{ExtendedColorType, ImageEncoder};
        use rayon::prelude::*;
        let table = srgb8_table();
        let exposed = ExposedSrgb8::new(table, exposure);
        let mut rgb8 = vec![0u8; self.pixels.len() * 3];
        rgb8.par_chunks_mut(3 * 4096)
            .zip(self.pixels.par_chunks(4096))
            .for_each(|(out, px)| {
                for (o, p) in out.chunks_exact_mut(3).zip(px) {
                    for (oc, c) in o.iter_mut().zip(p) {
                        *oc = match &exposed {
                            Some(e) => e.code(*c),
                            None => srgb8_from_table(table, *c as f64 * exposure),
                        };
                    }
                }
            });
        let mut out = Vec::new();
        PngEncoder::new_with_quality(&mut out, CompressionType::Fast, PNG_FILTER)
            .write_image(&rgb8, self.width, self.height, ExtendedColorType::Rgb8)
            .map_err(|e| ImageError::Png(e.to_string()))?;
        Ok(out)
    }
}

/// Bits of an f32 below [`Image::auto_exposure`]'s histogram buckets.
const AUTO_EXPOSURE_SHIFT: u32 = 19;

/// [`Image::auto_exposure`]'s buckets: every non-negative f32 bit pattern up to infinity
/// (`0x7f80_0000 >> 19` = 4080) has one.
const AUTO_EXPOSURE_BUCKETS: usize = 4096;

/// The PNG row filter. Measured on a 512x512 Cornell render (`CompressionType::Fast`,
/// medians of 21, two runs): `Adaptive` (all five per row) 1.80-2.06 ms and 169.9 kB,
/// `Paeth` 1.61-1.81 ms and 171.9 kB, `Up` 1.32-1.58 ms and 208.1 kB, no filter 0.9 ms
/// and 787 kB. Paeth: a tenth of the encoder's time for 1% more bytes.
const PNG_FILTER: image::codecs::png::FilterType = image::codecs::png::FilterType::Paeth;

/// The linear-to-sRGB table of [`Image::to_png`]: the 256 code thresholds, and where to
/// start looking among them for a value in each of [`SRGB8_BUCKETS`] buckets.
struct Srgb8Table {
    /// `thresholds[k]` (k in 1..=255) is the smallest linear value whose sRGB code is at
    /// least k: the inverse transfer of `(k - 0.5) / 255`. `thresholds[0]` is never read.
    thresholds: [f64; 256],
    /// `start[b]`: the code of the smallest value in bucket `b` (see [`srgb8_bucket`]).
    start: [u8; SRGB8_BUCKETS],
}

/// Mantissa bits (beyond the exponent) that pick a bucket: 128 buckets per binade, each
/// 1/128 of its binade wide, narrower than the gap between two codes everywhere (the
/// widest, at 0.5, spans 0.66 of a code), so a lookup steps up at most once (tested).
const SRGB8_MANTISSA_BITS: u32 = 7;

/// The buckets cover [2^-13, 1), 13 binades, which holds every threshold from
/// `thresholds[1]` (1.52e-4) to `thresholds[255]` (0.991).
const SRGB8_BUCKETS: usize = 13 << SRGB8_MANTISSA_BITS;

/// Bits of an f64 below a bucket's: the mantissa bits that do not pick it.
const SRGB8_SHIFT: u32 = 52 - SRGB8_MANTISSA_BITS;

/// The bit pattern of 2^-13, where bucket 0 starts.
const SRGB8_ORIGIN: u64 = ((1023 - 13) as u64) << 52;

/// The bucket of `x` in [2^-13, 1): its binary exponent and top mantissa bits, counted from
/// 2^-13 (a non-negative f64's bit pattern grows with its value).
fn srgb8_bucket(x: f64) -> usize {
    ((x.to_bits() - SRGB8_ORIGIN) >> SRGB8_SHIFT) as usize
}

/// The smallest value in bucket `b` (`b = SRGB8_BUCKETS` gives 1, the end of the last).
fn srgb8_bucket_lowest(b: u64) -> f64 {
    f64::from_bits((b << SRGB8_SHIFT) + SRGB8_ORIGIN)
}

fn srgb8_table() -> &'static Srgb8Table {
    static T: std::sync::OnceLock<Srgb8Table> = std::sync::OnceLock::new();
    T.get_or_init(|| {
        let mut thresholds = [f64::NEG_INFINITY; 256];
        for (k, tk) in thresholds.iter_mut().enumerate().skip(1) {
            let s = (k as f64 - 0.5) / 255.0;
            *tk = if s <= 0.040_45 {
                s / 12.92
            } else {
                ((s + 0.055) / 1.055).powf(2.4)
            };
        }
        let mut start = [0u8; SRGB8_BUCKETS];
        for (b, sb) in start.iter_mut().enumerate() {
            *sb = srgb8_by_search(&thresholds, srgb8_bucket_lowest(b as u64));
        }
        Srgb8Table { thresholds, start }
    })
}

/// [`srgb8`] by a branch-free binary search of the thresholds: 8 dependent comparisons
/// (the table's reference, and how its buckets are filled).
fn srgb8_by_search(t: &[f64; 256], x: f64) -> u8 {
    let mut k = 0usize;
    for step in [128, 64, 32, 16, 8, 4, 2, 1] {
        if x >= t[k + step] {
            k += step;
        }
    }
    k as u8
}

/// [`srgb8`] from [`srgb8_table`]: the bucket's first code, then at most one step up. The
/// `powf` of every channel took 16 ms of a 512x512 request, and the binary search (8
/// dependent loads) made the PNG 12.8 ms on one thread, against 5.8 ms now. This gives the
/// search's answer for every input (tested), which equals [`srgb8`] except within rounding
/// of a threshold. NaN maps to 0, like a negative value.
fn srgb8_from_table(table: &Srgb8Table, x: f64) -> u8 {
    let t = &table.thresholds;
    if x.is_nan() || x < t[1] {
        return 0;
    }
    if x >= t[255] {
        return 255;
    }
    // Here t[1] <= x < t[255], inside the buckets' [2^-13, 1).
    let mut k = table.start[srgb8_bucket(x)] as usize;
    // Ends by k = 254 at the latest, as x < t[255].
    while x >= t[k + 1] {
        k += 1;
    }
    k as u8
}

/// [`srgb8_from_table`] of `c * exposure` for every f32 `c`, for one positive finite
/// exposure, without the product: the thresholds are carried over to `c` itself
/// (`above[k]`, the smallest non-negative f32 whose product reaches the code's threshold
/// `t[k]`; the product is monotone in `c`, so `c >= above[k]` exactly when
/// `c * exposure >= t[k]`). A channel takes the code of its bucket's smallest value (the
/// top 16 bits of `c`: sign, exponent and 7 mantissa bits), then steps up while it
/// reaches the next threshold: the same code for every input (tested). The bucketed
/// lookup of the product was 29 instructions a channel, more than the PNG encoder's
/// deflate. Building it costs 255 binary searches of 31 steps and one pass over the
/// buckets (32,641), an eighth of a 512x512 image's channels.
struct ExposedSrgb8 {
    /// `above[k]` for k in 1..=255 (`above[0]` = 0, never read; `above[256]` = NaN, which
    /// no value reaches, so that the first step needs no bound test).
    above: [f32; 257],
    /// Per bucket of a non-negative `c` (bucket [`EXPOSED_INF_BUCKET`] holds infinity and
    /// NaNs: start 0, so that NaN stays 0 and infinity steps up to 255).
    start: Vec<u8>,
}

/// The bucket of +infinity, whose top 16 bits some NaNs share; above it only NaNs and
/// negative values (sign bit set), whose code is 0.
const EXPOSED_INF_BUCKET: u32 = 0x7f80;

impl ExposedSrgb8 {
    /// `None` unless `exposure` is positive and finite (the product must grow with `c`).
    fn new(table: &Srgb8Table, exposure: f64) -> Option<ExposedSrgb8> {
        if !(exposure > 0.0 && exposure.is_finite()) {
            return None;
        }
        let t = &table.thresholds;
        let mut above = [0.0f32; 257];
        above[256] = f32::NAN;
        for (k, a) in above.iter_mut().enumerate().take(256).skip(1) {
            // The smallest bit pattern in [0, +inf] whose value times the exposure reaches
            // t[k]: +inf always does (t[k] is finite), so the search ends inside.
            let (mut lo, mut hi) = (0u32, f32::INFINITY.to_bits());
            while lo < hi {
                let mid = lo + (hi - lo) / 2;
                if f32::from_bits(mid) as f64 * exposure >= t[k] {
                    hi = mid;
                } else {
                    lo = mid + 1;
                }
            }
            *a = f32::from_bits(lo);
        }
        // Buckets in order, each starting from the code of its smallest value.
        let mut k = 0usize;
        let start = (0..=EXPOSED_INF_BUCKET)
            .map(|b| {
                if b == EXPOSED_INF_BUCKET {
                    return 0;
                }
                let lowest = f32::from_bits(b << 16);
                while k < 255 && lowest >= above[k + 1] {
                    k += 1;
                }
                k as u8
            })
            .collect();
        Some(ExposedSrgb8 { above, start })
    }

    /// The code of `c * exposure`.
    #[inline]
    fn code(&self, c: f32) -> u8 {
        let b = c.to_bits() >> 16;
        let Some(&start) = self.start.get(b as usize) else {
            // Negative or NaN.
            return 0;
        };
        // False for NaN. A bucket's products span at most 2^-7 of their smallest, and
        // the code grows by at most 255 * 1.055 / 2.4 = 112 per unit of ln x (at x = 1),
        // so by under 0.9 within a bucket: at most one step, taken without a branch (as
        // a branch it went either way at random, and its mispredictions were most of a
        // PNG's conversion time). More steps only for infinity, which no rendered pixel
        // holds; `above[256]` is NaN, so 255 never steps.
        let k = start as usize;
        let mut k = k + usize::from(c >= self.above[k + 1]);
        while k < 255 && c >= self.above[k + 1] {
            k += 1;
        }
        k as u8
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

/// The image of `n x n` block means (a partial block at the right or bottom edge is the
/// mean of its pixels): comparisons on blocks ignore per-pixel sampling differences, such
/// as a second pass that resampled different pixels. `n` 0 is read as 1.
pub fn block_means(img: &Image, n: usize) -> Image {
    let n = n.max(1);
    let (w, h) = (img.width as usize, img.height as usize);
    let (bw, bh) = (w.div_ceil(n), h.div_ceil(n));
    let mut out = Image::new(bw as u32, bh as u32);
    for by in 0..bh {
        for bx in 0..bw {
            let mut s = [0.0f64; 3];
            let mut k = 0usize;
            for y in by * n..((by + 1) * n).min(h) {
                for x in bx * n..((bx + 1) * n).min(w) {
                    let p = img.pixels[y * w + x];
                    for c in 0..3 {
                        s[c] += p[c] as f64;
                    }
                    k += 1;
                }
            }
            // Guard: every block holds at least one pixel.
            out.pixels[by * bw + bx] = s.map(|x| (x / k.max(1) as f64) as f32);
        }
    }
    out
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
    fn auto_exposure_is_the_exact_99th_percentile() {
        // Against a full sort of the positive finite luminances, on images with values
        // over many binades (subnormal to beyond f32's range), ties, and pixels that do
        // not count (zero, negative, NaN, infinite); one pixel; a black image.
        let mut r = crate::geom::rng::Rng::new(4, 0, 0);
        for (w, h) in [(64u32, 48u32), (1, 1), (7, 3), (200, 100)] {
            let mut img = Image::new(w, h);
            for p in img.pixels.iter_mut() {
                let u = r.next_f64();
                *p = if u < 0.05 {
                    [0.0; 3]
                } else if u < 0.07 {
                    [f32::NAN, 1.0, 1.0]
                } else if u < 0.08 {
                    [f32::INFINITY, 0.0, 0.0]
                } else if u < 0.1 {
                    [-1.0, -2.0, 0.0]
                } else if u < 0.2 {
                    [0.25, 0.5, 0.125]
                } else if u < 0.23 {
                    // Luminances at and beyond f32's range (the top bucket), where the 99th
                    // percentile then lies.
                    [f32::MAX, f32::MAX * (r.next_f64() as f32), f32::MAX]
                } else if u < 0.25 {
                    // Subnormal.
                    [1e-42, 3e-43 * (r.next_f64() as f32), 0.0]
                } else {
                    let v = (r.next_f64() * 20.0 - 12.0).exp2() as f32;
                    [v, v * 0.5, v * 2.0]
                };
            }
            let mut lum: Vec<f64> = img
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
            lum.sort_by(f64::total_cmp);
            let want = if lum.is_empty() {
                1.0
            } else {
                1.0 / lum[((lum.len() - 1) as f64 * 0.99) as usize]
            };
            assert_eq!(img.auto_exposure(), want, "{w}x{h}");
        }
        assert_eq!(Image::new(5, 5).auto_exposure(), 1.0);
    }

    #[test]
    fn srgb_table_matches_the_transfer_function() {
        let table = srgb8_table();
        let t = &table.thresholds;
        let mut r = crate::geom::rng::Rng::new(3, 0, 0);
        let mut near = 0;
        for i in 0..1_000_000 {
            // Uniform on [-0.1, 1.2] and log-uniform over 1e-6..1 (the dark end).
            let x = if i % 2 == 0 {
                r.next_f64() * 1.3 - 0.1
            } else {
                10f64.powf(-6.0 * r.next_f64())
            };
            let (a, b) = (srgb8_from_table(table, x), srgb8(x));
            if a != b {
                // Only where x is within rounding of the threshold between the two codes.
                let k = a.max(b) as usize;
                assert!(
                    (x - t[k]).abs() <= 1e-12 * t[k],
                    "x {x}: table {a}, formula {b}"
                );
                near += 1;
            }
        }
        assert!(near < 10, "{near} mismatches");
        for x in [
            f64::NAN,
            f64::NEG_INFINITY,
            -1.0,
            0.0,
            1.0,
            2.0,
            f64::INFINITY,
        ] {
            assert_eq!(srgb8_from_table(table, x), srgb8(x), "{x}");
        }
    }

    /// The bucketed lookup gives the binary search's code for every input, including the
    /// values at, just below and just above every threshold and every bucket boundary (where
    /// a wrong start code or a missed step would show), and the ends of the range.
    #[test]
    fn bucketed_srgb_lookup_equals_the_binary_search() {
        let table = srgb8_table();
        let t = &table.thresholds;
        let mut xs = vec![
            f64::NAN,
            f64::NEG_INFINITY,
            -0.0,
            0.0,
            1.0,
            2.0,
            f64::INFINITY,
        ];
        let around = |x: f64| {
            let b = x.to_bits();
            [f64::from_bits(b - 1), x, f64::from_bits(b + 1)]
        };
        for &tk in &t[1..] {
            xs.extend(around(tk));
        }
        // The buckets span [2^-13, 1) exactly.
        assert_eq!(srgb8_bucket_lowest(0), 2f64.powi(-13));
        assert_eq!(srgb8_bucket_lowest(SRGB8_BUCKETS as u64), 1.0);
        for b in 0..=SRGB8_BUCKETS as u64 {
            xs.extend(around(srgb8_bucket_lowest(b)));
        }
        let mut r = crate::geom::rng::Rng::new(4, 0, 0);
        for _ in 0..1_000_000 {
            xs.push(10f64.powf(-5.0 * r.next_f64() + 0.1));
        }
        for x in xs {
            assert_eq!(srgb8_from_table(table, x), srgb8_by_search(t, x), "{x:e}");
        }
        // Every bucket steps up at most once: its largest value is at most one code above
        // its start.
        for b in 0..SRGB8_BUCKETS as u64 {
            let last = f64::from_bits(srgb8_bucket_lowest(b + 1).to_bits() - 1);
            let steps = srgb8_by_search(t, last) - table.start[b as usize];
            assert!(steps <= 1, "bucket {b}: {steps} steps");
        }
    }

    /// The per-exposure table gives the bucketed lookup's code of the product for every
    /// channel value: random bit patterns (every sign, binade, NaN payload, subnormals),
    /// the values at and around every bucket's start, and those whose product lies at and
    /// around every threshold; for exposures of many sizes. It refuses exposures the
    /// product would not grow with.
    #[test]
    fn exposed_srgb_table_equals_the_lookup_of_the_product() {
        let table = srgb8_table();
        let t = &table.thresholds;
        let mut r = crate::geom::rng::Rng::new(5, 0, 0);
        for exposure in [1.0, 0.37, 2.5e-3, 17.0, 1e-30, 3.3e30, 0.99] {
            let e = ExposedSrgb8::new(table, exposure).unwrap();
            let mut cs: Vec<f32> = vec![
                0.0,
                -0.0,
                f32::MIN_POSITIVE,
                f32::MAX,
                f32::INFINITY,
                f32::NEG_INFINITY,
                f32::NAN,
                f32::from_bits(0x7f80_0001),
                f32::from_bits(0xffc0_0000),
            ];
            for b in 0..=EXPOSED_INF_BUCKET {
                let c = f32::from_bits(b << 16);
                cs.extend([c, f32::from_bits((b << 16).saturating_sub(1))]);
            }
            for &tk in &t[1..] {
                let c = (tk / exposure) as f32;
                let bits = c.to_bits();
                cs.extend([f32::from_bits(bits - 1), c, f32::from_bits(bits + 1)]);
            }
            for _ in 0..200_000 {
                cs.push(f32::from_bits((r.next_f64() * 4294967296.0) as u32));
                cs.push((r.next_f64() * 1.5 / exposure) as f32);
            }
            for c in cs {
                assert_eq!(
                    e.code(c),
                    srgb8_from_table(table, c as f64 * exposure),
                    "{c:e} at {exposure}"
                );
            }
        }
        for bad in [0.0, -1.0, f64::NAN, f64::INFINITY] {
            assert!(ExposedSrgb8::new(table, bad).is_none());
        }
    }

    #[test]
    fn exr_round_trips_exactly_and_png_decodes() {
        let mut img = Image::new(7, 5);
        for (i, p) in img.pixels.iter_mut().enumerate() {
            *p = [i as f32 * 0.1, 1e-6 * i as f32, 100.0];
        }
        let back = Image::from_exr(&img.to_exr().unwrap()).unwrap();
        assert_eq!(back, img);
        // Every compression is lossless, on an image larger than one block or tile.
        let mut big = Image::new(300, 270);
        let mut r = crate::geom::rng::Rng::new(4, 0, 0);
        for p in big.pixels.iter_mut() {
            *p = [r.next_f32() * 50.0, r.next_f32() * 1e-4, 0.25];
        }
        let mut sizes = Vec::new();
        for (name, c) in ExrCompression::ALL {
            assert_eq!(ExrCompression::from_name(name), Some(c));
            let bytes = big.to_exr_with(c).unwrap();
            assert_eq!(Image::from_exr(&bytes).unwrap(), big, "{name}");
            sizes.push((name, bytes.len()));
        }
        assert_eq!(ExrCompression::from_name("gzip"), None);
        // The constant blue channel compresses: every scheme but none makes the file smaller.
        let none = sizes[0].1;
        assert!(sizes[1..].iter().all(|&(_, n)| n < none), "{sizes:?}");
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
