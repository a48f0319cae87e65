//! The MGF colour context (`c`, `cxy`, `cspec`, `cct`, `cmix`) and its conversion to linear
//! RGB (MGF-NOTES §4 *Colour*, §5.3-5.5).
//!
//! A [`Colour`] carries spectral *shape* only, never intensity: the intensity is the number of
//! the material component that uses the colour (`rd`, `td`, `rs`, `ts`, photometric fractions,
//! or `ed`, lm/m²). Like the reference library's `C_COLOR`, a colour is defined either by a
//! CIE 1931 2° chromaticity (x, y) or by a relative spectrum of 41 samples from 380 to 780 nm
//! in 10 nm steps, and caches the other representation and its luminous efficacy (lm/W).
//!
//! Conversion to renderable RGB ([`Colour::to_rgb`]) follows the MGF library's recipe
//! (`cvrgb.c`, DOC §6.1.1): take the component's value as CIE Y, form
//! X = Y·x/y, Z = Y·(1 − x − y)/y, multiply by the XYZ→RGB matrix of the "nominal CRT"
//! primaries with the *equal-energy* white point (so MGF's neutral grey maps to R = G = B), and
//! clamp negative channels to 0. Emission additionally divides by π·[`RADIANCE_EFFICACY`].

use std::sync::LazyLock;

use glam::{DMat3, DVec3};
use thiserror::Error;

/// Number of spectral samples of a colour: 380..=780 nm every 10 nm (LIB `C_CNSS`).
pub const SPECTRUM_SAMPLES: usize = 41;

/// Shortest wavelength of the spectral grid, in nanometres (LIB `C_CMINWL`).
pub const WAVELENGTH_MIN_NM: f64 = 380.0;

/// Longest wavelength of the spectral grid, in nanometres (LIB `C_CMAXWL`).
pub const WAVELENGTH_MAX_NM: f64 = 780.0;

/// Spacing of the spectral grid, in nanometres (LIB `C_CWLI`).
pub const WAVELENGTH_STEP_NM: f64 = 10.0;

/// Maximum luminous efficacy of radiation, in lm/W (at 555 nm; LIB `C_CLPWM`). A spectrum's
/// efficacy is this times the ȳ-weighted mean of its samples.
pub const MAX_LUMINOUS_EFFICACY: f64 = 683.0;

/// Luminous efficacy used to turn photometric emittance into radiometric radiance, in lm/W:
/// Radiance's convention for its "white", followed by `mgf2rad`.
///
/// A diffuse emitter with `ed` (lm/m²) has luminance `ed / π` (cd/m²); its radiance in
/// W·sr⁻¹·m⁻² per RGB channel is `ed / (π · 179)` times the channel of
/// `colour.to_rgb(1.0)`, i.e. `colour.to_rgb(ed / (PI * RADIANCE_EFFICACY))`.
pub const RADIANCE_EFFICACY: f64 = 179.0;

/// Lowest black-body temperature `cct` accepts, in kelvin (LIB `c_bbtemp`).
pub const CCT_MIN_KELVIN: f64 = 1000.0;

/// Lower bound of the `is_grey` chromaticity window, for both x and y (`mgf2rad`).
pub const GREY_MIN: f64 = 0.323;

/// Upper bound of the `is_grey` chromaticity window, for both x and y (`mgf2rad`).
pub const GREY_MAX: f64 = 0.343;

/// Slack allowed on `x + y <= 1` so that decimal input such as `cxy 0.7 0.3` is not rejected
/// for a rounding error.
const XY_SUM_SLACK: f64 = 1e-9;

/// Wavelength tolerance in nanometres when comparing sample positions with the grid.
const WL_EPS: f64 = 1e-6;

/// Smallest tristimulus sum, luminance or sample sum (of a spectrum with peak 1) that still
/// defines a chromaticity and an efficacy.
const SPECTRUM_TINY: f64 = 1e-12;

// CIE 1931 2° colour-matching functions, 380..=780 nm step 10 nm, ×1e4 (LIB `ccolor.c`
// `cie_xf`, `cie_yf`, `cie_zf`; identical to `_CIE_X/_Y/_Z` of the peer `colorspace.py`).
const CIE_X: [i32; SPECTRUM_SAMPLES] = [
    14, 42, 143, 435, 1344, 2839, 3483, 3362, 2908, 1954, 956, 320, 49, 93, 633, 1655, 2904, 4334,
    5945, 7621, 9163, 10263, 10622, 10026, 8544, 6424, 4479, 2835, 1649, 874, 468, 227, 114, 58,
    29, 14, 7, 3, 2, 1, 0,
];
const CIE_Y: [i32; SPECTRUM_SAMPLES] = [
    0, 1, 4, 12, 40, 116, 230, 380, 600, 910, 1390, 2080, 3230, 5030, 7100, 8620, 9540, 9950, 9950,
    9520, 8700, 7570, 6310, 5030, 3810, 2650, 1750, 1070, 610, 320, 170, 82, 41, 21, 10, 5, 2, 1,
    1, 0, 0,
];
const CIE_Z: [i32; SPECTRUM_SAMPLES] = [
    65, 201, 679, 2074, 6456, 13856, 17471, 17721, 16692, 12876, 8130, 4652, 2720, 1582, 782, 422,
    203, 87, 39, 21, 17, 11, 8, 3, 2, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0,
];

// Spectra of the imaginary CIE 1931 primaries, ×1e4 (LIB `ccolor.c` `cie_xp`, `cie_yp`,
// `cie_zp`): x·P_x + y·P_y + (1 − x − y)·P_z is the library's spectrum for chromaticity (x, y).
// Their sum is flat (≈ 3425 everywhere), so x = y = 1/3 gives an equal-energy spectrum.
const CIE_XP: [i32; SPECTRUM_SAMPLES] = [
    -174, -198, -195, -197, -202, -213, -235, -272, -333, -444, -688, -1232, -2393, -4497, -6876,
    -6758, -5256, -3100, -815, 1320, 3200, 4782, 5998, 6861, 7408, 7754, 7980, 8120, 8199, 8240,
    8271, 8292, 8309, 8283, 8469, 8336, 8336, 8336, 8336, 8336, 8336,
];
const CIE_YP: [i32; SPECTRUM_SAMPLES] = [
    -451, -431, -431, -430, -427, -417, -399, -366, -312, -204, 57, 691, 2142, 4990, 8810, 9871,
    9122, 7321, 5145, 3023, 1123, -473, -1704, -2572, -3127, -3474, -3704, -3846, -3927, -3968,
    -3999, -4021, -4038, -4012, -4201, -4066, -4066, -4066, -4066, -4066, -4066,
];
const CIE_ZP: [i32; SPECTRUM_SAMPLES] = [
    4051, 4054, 4052, 4053, 4054, 4056, 4059, 4064, 4071, 4074, 4056, 3967, 3677, 2933, 1492, 313,
    -440, -795, -904, -918, -898, -884, -869, -863, -855, -855, -851, -848, -847, -846, -846, -846,
    -845, -846, -843, -845, -845, -845, -845, -845, -845,
];

/// A relative spectrum on the 41-point grid (dimensionless; scale irrelevant).
type Spectrum = [f64; SPECTRUM_SAMPLES];

/// The colour-matching tables as `f64`, plus each function normalised to unit sum.
struct CieTables {
    /// ȳ(λ) as tabulated (peak 0.995 at 550 and 560 nm), for efficacies.
    y_bar: Spectrum,
    /// x̄, ȳ, z̄ each divided by its own sum (LIB `c_ccvt`), so a flat spectrum has X = Y = Z.
    normalised: [Spectrum; 3],
    /// Spectra of the imaginary primaries P_x, P_y, P_z.
    primaries: [Spectrum; 3],
}

static CIE: LazyLock<CieTables> = LazyLock::new(|| {
    let scaled = |t: &[i32; SPECTRUM_SAMPLES]| t.map(|v| f64::from(v) * 1e-4);
    let unit_sum = |t: &[i32; SPECTRUM_SAMPLES]| {
        let s = scaled(t);
        let sum: f64 = s.iter().sum();
        // Guard: every CIE table has a positive sum (≈ 10.68); the check keeps this total.
        let inv = if sum > 0.0 { 1.0 / sum } else { 0.0 };
        s.map(|v| v * inv)
    };
    CieTables {
        y_bar: scaled(&CIE_Y),
        normalised: [unit_sum(&CIE_X), unit_sum(&CIE_Y), unit_sum(&CIE_Z)],
        primaries: [scaled(&CIE_XP), scaled(&CIE_YP), scaled(&CIE_ZP)],
    }
});

/// Why a colour entity was rejected. Every message names the entity and the offending value.
#[derive(Clone, Debug, PartialEq, Error)]
pub enum ColourError {
    /// An argument or a computed sample is NaN or infinite.
    #[error("{entity}: {what} = {value} is not a finite number")]
    NotFinite {
        /// The MGF entity (`cxy`, `cspec`, `cct`, `cmix`).
        entity: &'static str,
        /// Which argument.
        what: &'static str,
        /// The offending value.
        value: f64,
    },
    /// `cxy` with x < 0.
    #[error("cxy: x = {x} is negative")]
    NegativeX {
        /// The offending x.
        x: f64,
    },
    /// `cxy` with y ≤ 0 (the conversion to XYZ divides by y).
    #[error("cxy: y = {y} must be positive (the conversion to XYZ divides by y)")]
    NonPositiveY {
        /// The offending y.
        y: f64,
    },
    /// `cxy` with x + y > 1.
    #[error("cxy: x + y = {sum} exceeds 1")]
    SumExceedsOne {
        /// The offending x + y.
        sum: f64,
    },
    /// `cspec` with fewer than two samples.
    #[error("cspec: needs at least 2 samples, got {count}")]
    TooFewSamples {
        /// Number of samples given.
        count: usize,
    },
    /// `cspec` with λmax ≤ λmin.
    #[error("cspec: lambda_max = {lambda_max} nm must exceed lambda_min = {lambda_min} nm")]
    EmptyRange {
        /// λmin in nm.
        lambda_min: f64,
        /// λmax in nm.
        lambda_max: f64,
    },
    /// `cspec` whose samples all lie outside 380..780 nm.
    #[error("cspec: no sample of the range {lambda_min}..{lambda_max} nm lies within 380..780 nm")]
    OutsideVisible {
        /// λmin in nm.
        lambda_min: f64,
        /// λmax in nm.
        lambda_max: f64,
    },
    /// The spectrum is zero at every grid point.
    #[error("{entity}: spectrum is zero on the 380..780 nm grid")]
    ZeroSpectrum {
        /// The MGF entity.
        entity: &'static str,
    },
    /// The spectrum (with negative samples, or only where the CIE curves vanish) has no
    /// positive luminance, tristimulus sum or sample sum, so its chromaticity or efficacy is
    /// undefined.
    #[error("{entity}: spectrum has {quantity} {value} <= 0, so its colour is undefined")]
    Unphysical {
        /// The MGF entity.
        entity: &'static str,
        /// Which quantity: "luminance Y", "tristimulus sum X+Y+Z" or "sample sum".
        quantity: &'static str,
        /// Its value for the spectrum normalised to peak 1.
        value: f64,
    },
    /// `cct` below 1000 K.
    #[error("cct: temperature {kelvin} K is below 1000 K")]
    TemperatureTooLow {
        /// The offending temperature in kelvin.
        kelvin: f64,
    },
    /// `cmix` with fewer than two (weight, colour) pairs.
    #[error("cmix: needs at least 2 (weight, colour) pairs, got {count}")]
    TooFewIngredients {
        /// Number of pairs given.
        count: usize,
    },
    /// `cmix` whose weights do not add up to a positive, finite total.
    #[error("cmix: total weight {total} must be positive")]
    NonPositiveTotalWeight {
        /// The sum of the weights.
        total: f64,
    },
    /// An ingredient of a spectral `cmix` has no positive luminance to normalise by.
    #[error("cmix: ingredient {index} has luminance {luminance} <= 0 and cannot be weighted")]
    IngredientWithoutLuminance {
        /// Zero-based position of the pair.
        index: usize,
        /// Its luminance (spectrum normalised to peak 1).
        luminance: f64,
    },
    /// A chromaticity `cmix` (with negative weights) whose result has no positive tristimulus
    /// sum or falls outside the chromaticity triangle.
    #[error("cmix: result (x, y) = ({x}, {y}) lies outside the chromaticity triangle")]
    MixOutOfGamut {
        /// Resulting x (NaN if undefined).
        x: f64,
        /// Resulting y (NaN if undefined).
        y: f64,
    },
    /// A set of RGB primaries that does not span XYZ (a primary or the white has y ≤ 0, or the
    /// primaries are collinear).
    #[error("RGB primaries: {reason}")]
    DegeneratePrimaries {
        /// What is wrong.
        reason: &'static str,
    },
}

/// An MGF colour context: spectral shape, no intensity (MGF-NOTES §5.4).
///
/// Invariants kept by every constructor: all cached numbers are finite, `y > 0` (so the
/// conversion X = Y·x/y is defined), the spectrum has peak |sample| = 1 and a positive sum, and
/// the efficacy is positive. For colours from `cxy` and from chromaticity mixing,
/// x ≥ 0 and x + y ≤ 1; a spectrum with negative samples (allowed by `cspec`, for
/// complementary bases used with `cmix`) may have a chromaticity outside the triangle.
#[derive(Clone, Debug, PartialEq)]
pub struct Colour {
    /// True when defined by `cspec`, `cct` or a spectral `cmix`; false for `cxy`, a
    /// chromaticity `cmix` and the default grey.
    spectral: bool,
    /// Relative spectrum on the 41-point grid, peak |sample| = 1. For chromaticity-defined
    /// colours, the library's reconstruction from the imaginary primaries (clipped at 0).
    spectrum: Spectrum,
    /// CIE 1931 chromaticity x.
    x: f64,
    /// CIE 1931 chromaticity y (> 0).
    y: f64,
    /// Luminous efficacy of the spectrum, lm/W.
    efficacy: f64,
}

impl Default for Colour {
    /// The MGF default colour: equal-energy grey, x = y = 1/3, flat spectrum, efficacy
    /// 683 · Σȳ / 41 ≈ 178.006 lm/W (LIB `C_DEFCOLOR`). Chromaticity-defined, as in the library.
    fn default() -> Self {
        let spectrum = [1.0; SPECTRUM_SAMPLES];
        Colour {
            spectral: false,
            efficacy: spectrum_efficacy(&spectrum),
            spectrum,
            x: 1.0 / 3.0,
            y: 1.0 / 3.0,
        }
    }
}

impl Colour {
    /// `cxy x y`: a CIE 1931 2° chromaticity.
    ///
    /// # Errors
    /// [`ColourError::NotFinite`] for NaN/∞; [`ColourError::NegativeX`] if x < 0;
    /// [`ColourError::NonPositiveY`] if y ≤ 0 (the spec allows y = 0, but the conversion to
    /// XYZ divides by y); [`ColourError::SumExceedsOne`] if x + y > 1 (beyond 1e-9 of slack).
    pub fn from_cxy(x: f64, y: f64) -> Result<Colour, ColourError> {
        check_finite("cxy", "x", x)?;
        check_finite("cxy", "y", y)?;
        if x < 0.0 {
            return Err(ColourError::NegativeX { x });
        }
        if y <= 0.0 {
            return Err(ColourError::NonPositiveY { y });
        }
        if x + y > 1.0 + XY_SUM_SLACK {
            return Err(ColourError::SumExceedsOne { sum: x + y });
        }
        Colour::from_chromaticity("cxy", x, y)
    }

    /// `cspec λmin λmax v1 … vN`: a relative spectrum sampled at N evenly spaced wavelengths
    /// (nm) from `lambda_min` to `lambda_max` inclusive. Scale is irrelevant; negative samples
    /// are allowed.
    ///
    /// Resampling onto the 10 nm grid (MGF-NOTES §5.4): samples outside 380..780 nm are
    /// dropped; grid points outside the remaining sample range are 0. If the spacing is 10 nm or
    /// coarser, the grid value is the linear interpolation of the samples. If it is finer, the
    /// grid value is the box average over the 10 nm band centred on the grid point (clipped to
    /// the sample range) of the piecewise-linear spectrum — box-averaging and interpolation in
    /// one step; for 5 nm data this is (v(λ−5) + 2v(λ) + v(λ+5)) / 4. The result is scaled to
    /// peak |sample| = 1.
    ///
    /// # Errors
    /// [`ColourError::TooFewSamples`] for N < 2; [`ColourError::NotFinite`] for a NaN/∞
    /// wavelength or sample; [`ColourError::EmptyRange`] if λmax ≤ λmin;
    /// [`ColourError::OutsideVisible`] if λmax ≤ 380, λmin ≥ 780 or no sample lies in
    /// 380..780; [`ColourError::ZeroSpectrum`] if the resampled spectrum is all zero;
    /// [`ColourError::Unphysical`] if it has no positive luminance, tristimulus sum or sample
    /// sum.
    pub fn from_cspec(
        lambda_min: f64,
        lambda_max: f64,
        samples: &[f64],
    ) -> Result<Colour, ColourError> {
        // Validate the arguments (MGF-NOTES §4)
        check_finite("cspec", "lambda_min", lambda_min)?;
        check_finite("cspec", "lambda_max", lambda_max)?;
        if samples.len() < 2 {
            return Err(ColourError::TooFewSamples {
                count: samples.len(),
            });
        }
        for &v in samples {
            check_finite("cspec", "sample", v)?;
        }
        if lambda_max <= lambda_min {
            return Err(ColourError::EmptyRange {
                lambda_min,
                lambda_max,
            });
        }
        let outside = ColourError::OutsideVisible {
            lambda_min,
            lambda_max,
        };
        if lambda_max <= WAVELENGTH_MIN_NM || lambda_min >= WAVELENGTH_MAX_NM {
            return Err(outside);
        }
        // Guard: samples.len() >= 2, so the divisor is >= 1; λmax > λmin makes step > 0
        // unless it underflows, which the next check catches.
        let step = (lambda_max - lambda_min) / (samples.len() - 1) as f64;
        if !(step > 0.0 && step.is_finite()) {
            return Err(outside);
        }

        // Drop the samples outside 380..780 nm
        let last_index = samples.len() - 1;
        // Guard: step > 0 (checked above). Float-to-int casts saturate, so huge quotients are
        // safe; the clamps keep the indices inside the slice.
        let first = ((WAVELENGTH_MIN_NM - WL_EPS - lambda_min) / step)
            .ceil()
            .max(0.0) as usize;
        let last = (((WAVELENGTH_MAX_NM + WL_EPS - lambda_min) / step)
            .floor()
            .max(0.0) as usize)
            .min(last_index);
        if first > last {
            return Err(outside);
        }
        let kept = &samples[first..=last];
        let kept_min = lambda_min + step * first as f64;
        let kept_max = lambda_min + step * last as f64;
        let fine = step < WAVELENGTH_STEP_NM - WL_EPS;

        // Resample onto the 10 nm grid
        let mut grid = [0.0; SPECTRUM_SAMPLES];
        for (i, g) in grid.iter_mut().enumerate() {
            let wl = grid_wavelength(i);
            if wl < kept_min - WL_EPS || wl > kept_max + WL_EPS {
                continue;
            }
            *g = if fine {
                band_mean(kept, kept_min, step, wl - 5.0, wl + 5.0)
            } else {
                interpolate(kept, kept_min, step, wl)
            };
        }
        Colour::from_spectrum("cspec", grid)
    }

    /// `cct T`: the black-body (Planck) spectrum at `kelvin` K, sampled at the 41 grid
    /// wavelengths with c2 = 1.4388e-2 m·K and normalised to peak 1 (MGF-NOTES §5.4; the
    /// library normalises at the Wien peak, which changes only the irrelevant scale). Computed
    /// in logarithms, so any finite temperature is safe.
    ///
    /// # Errors
    /// [`ColourError::NotFinite`] for NaN/∞; [`ColourError::TemperatureTooLow`] if T < 1000 K.
    pub fn from_cct(kelvin: f64) -> Result<Colour, ColourError> {
        check_finite("cct", "temperature", kelvin)?;
        if kelvin < CCT_MIN_KELVIN {
            return Err(ColourError::TemperatureTooLow { kelvin });
        }
        const C2: f64 = 1.4388e-2; // second radiation constant, m·K
        // ln B(λ) up to a constant: −5 ln λ − ln(exp(c2/(λT)) − 1).
        let mut log_b = [0.0; SPECTRUM_SAMPLES];
        for (i, lb) in log_b.iter_mut().enumerate() {
            let wl = grid_wavelength(i) * 1e-9; // metres
            // Guard: wl >= 3.8e-7 m and kelvin >= 1000, so the divisor is positive; the
            // quotient is at most 37.9 (no overflow in exp_m1) and at least ~1e-304 > 0 for
            // any finite T, so exp_m1 > 0 and its logarithm is finite.
            let a = C2 / (wl * kelvin);
            *lb = -5.0 * wl.ln() - a.exp_m1().ln();
        }
        let peak = log_b.iter().copied().fold(f64::NEG_INFINITY, f64::max);
        let spectrum = log_b.map(|lb| (lb - peak).exp());
        Colour::from_spectrum("cct", spectrum)
    }

    /// `cmix w1 c1 w2 c2 …`: a mixture of colours whose weights are relative **luminances**
    /// (only their ratios matter; individual weights may be negative, for complementary
    /// bases, but the total must be positive).
    ///
    /// If any ingredient is spectral, the mixture is spectral: Σ wᵢ·sᵢ(λ)/Yᵢ with Yᵢ the
    /// ingredient's luminance (chromaticity ingredients use their reconstructed spectrum), then
    /// renormalised. Otherwise it is mixed in chromaticity space (MGF-NOTES §5.4):
    /// x = Σ(wᵢxᵢ/yᵢ) / Σ(wᵢ/yᵢ), y = Σwᵢ / Σ(wᵢ/yᵢ).
    ///
    /// # Errors
    /// [`ColourError::TooFewIngredients`] for fewer than 2 pairs; [`ColourError::NotFinite`]
    /// for a NaN/∞ weight; [`ColourError::NonPositiveTotalWeight`] if Σwᵢ ≤ 0 (or overflows);
    /// [`ColourError::IngredientWithoutLuminance`], [`ColourError::ZeroSpectrum`] or
    /// [`ColourError::Unphysical`] for a degenerate spectral mixture;
    /// [`ColourError::MixOutOfGamut`] for a chromaticity mixture (negative weights) that leaves
    /// the chromaticity triangle.
    pub fn mix(ingredients: &[(f64, &Colour)]) -> Result<Colour, ColourError> {
        if ingredients.len() < 2 {
            return Err(ColourError::TooFewIngredients {
                count: ingredients.len(),
            });
        }
        for &(w, _) in ingredients {
            check_finite("cmix", "weight", w)?;
        }
        let total: f64 = ingredients.iter().map(|&(w, _)| w).sum();
        if !(total > 0.0 && total.is_finite()) {
            return Err(ColourError::NonPositiveTotalWeight { total });
        }

        // Spectral mixing: weights act on luminance-normalised spectra
        if ingredients.iter().any(|(_, c)| c.spectral) {
            let mut mixed = [0.0; SPECTRUM_SAMPLES];
            for (index, &(w, c)) in ingredients.iter().enumerate() {
                let luminance = spectrum_xyz(&c.spectrum).y;
                // Guard: the division below needs a positive luminance.
                if luminance.is_nan() || luminance <= SPECTRUM_TINY {
                    return Err(ColourError::IngredientWithoutLuminance { index, luminance });
                }
                let k = w / luminance;
                for (m, s) in mixed.iter_mut().zip(c.spectrum.iter()) {
                    *m += k * s;
                }
            }
            return Colour::from_spectrum("cmix", mixed);
        }

        // Chromaticity mixing (each ingredient's XYZ scaled to Y = wᵢ, summed)
        let mut sum_w_over_y = 0.0;
        let mut sum_wx_over_y = 0.0;
        for &(w, c) in ingredients {
            // Guard: y > 0 is an invariant of every Colour.
            let k = w / c.y;
            sum_w_over_y += k;
            sum_wx_over_y += k * c.x;
        }
        // Guard: the divisions below need Σ wᵢ/yᵢ (∝ X+Y+Z of the mixture) positive and finite.
        if !(sum_w_over_y > 0.0 && sum_w_over_y.is_finite() && sum_wx_over_y.is_finite()) {
            return Err(ColourError::MixOutOfGamut {
                x: f64::NAN,
                y: f64::NAN,
            });
        }
        let x = sum_wx_over_y / sum_w_over_y;
        let y = total / sum_w_over_y;
        if !(x >= -XY_SUM_SLACK && y > 0.0 && x + y <= 1.0 + XY_SUM_SLACK) {
            return Err(ColourError::MixOutOfGamut { x, y });
        }
        Colour::from_chromaticity("cmix", x.max(0.0), y)
    }

    /// CIE 1931 chromaticity (x, y). y > 0 always.
    pub fn xy(&self) -> (f64, f64) {
        (self.x, self.y)
    }

    /// Luminous efficacy of the colour's spectrum, lm/W: 683 · Σȳ(λ)s(λ) / Σs(λ) over the
    /// 41-point grid (178.006 for equal-energy white). For chromaticity-defined colours it is
    /// computed from the reconstructed spectrum. Always finite and positive.
    pub fn efficacy(&self) -> f64 {
        self.efficacy
    }

    /// `mgf2rad`'s grey test: both x and y in [0.323, 0.343].
    pub fn is_grey(&self) -> bool {
        (GREY_MIN..=GREY_MAX).contains(&self.x) && (GREY_MIN..=GREY_MAX).contains(&self.y)
    }

    /// True when the colour was defined spectrally (`cspec`, `cct`, or a `cmix` with a spectral
    /// ingredient); false for `cxy`, chromaticity mixtures and the default grey.
    pub fn is_spectral(&self) -> bool {
        self.spectral
    }

    /// The relative spectrum on the grid 380, 390, …, 780 nm, peak |sample| = 1
    /// (dimensionless). For chromaticity-defined colours this is the library's approximate
    /// reconstruction (MGF-NOTES §5.4), exactly flat for the default grey. For spectral
    /// rendering, scale it so that its ȳ-weighted value equals the component's number.
    pub fn spectrum(&self) -> &[f64; SPECTRUM_SAMPLES] {
        &self.spectrum
    }

    /// Linear RGB (nominal CRT primaries, equal-energy white) of this colour at CIE luminance
    /// `value_y` (MGF-NOTES §5.5): X = Y·x/y, Z = Y·(1 − x − y)/y, then the XYZ→RGB matrix of
    /// [`NOMINAL_CRT`], negative channels clamped to 0.
    ///
    /// `value_y` is the component's number: a photometric fraction for `rd`/`td`/`rs`/`ts`, or
    /// `ed / (π · RADIANCE_EFFICACY)` for a radiance in W·sr⁻¹·m⁻² per channel.
    ///
    /// Never returns NaN, ∞ or a negative channel: a `value_y` that is NaN, infinite or ≤ 0
    /// gives black, and a channel that would overflow saturates at `f64::MAX`.
    pub fn to_rgb(&self, value_y: f64) -> DVec3 {
        if !(value_y.is_finite() && value_y > 0.0) {
            return DVec3::ZERO;
        }
        // Guard: y > 0 is an invariant of every Colour; re-checked so the division never sees 0.
        if self.y.is_nan() || self.y <= 0.0 {
            return DVec3::ZERO;
        }
        // RGB of (x, y, z) is RGB of XYZ scaled by y/Y; clamp, then rescale by Y/y (> 0).
        let unit = nominal_crt_xyz_to_rgb() * DVec3::new(self.x, self.y, 1.0 - self.x - self.y);
        let k = value_y / self.y; // may be +∞ for a tiny y: handled per channel
        let channel = |c: f64| {
            if c > 0.0 { (c * k).min(f64::MAX) } else { 0.0 }
        };
        DVec3::new(channel(unit.x), channel(unit.y), channel(unit.z))
    }

    /// Builds a chromaticity-defined colour; the caller has validated (x, y).
    fn from_chromaticity(entity: &'static str, x: f64, y: f64) -> Result<Colour, ColourError> {
        let spectrum = chromaticity_spectrum(x, y);
        let peak = spectrum.iter().copied().fold(0.0, f64::max);
        // Guard: inside the triangle the reconstruction always has a positive sample.
        if peak.is_nan() || peak < f64::MIN_POSITIVE {
            return Err(ColourError::ZeroSpectrum { entity });
        }
        let spectrum = spectrum.map(|s| s / peak);
        let efficacy = spectrum_efficacy(&spectrum);
        if !(efficacy > 0.0 && efficacy.is_finite()) {
            return Err(ColourError::Unphysical {
                entity,
                quantity: "efficacy",
                value: efficacy,
            });
        }
        Ok(Colour {
            spectral: false,
            spectrum,
            x,
            y,
            efficacy,
        })
    }

    /// Builds a spectrally defined colour: normalises a grid spectrum to peak |sample| = 1 and
    /// derives (x, y) and the efficacy.
    fn from_spectrum(entity: &'static str, raw: Spectrum) -> Result<Colour, ColourError> {
        let peak = raw.iter().fold(0.0_f64, |m, v| m.max(v.abs()));
        check_finite(entity, "spectrum peak", peak)?;
        if raw.iter().any(|v| !v.is_finite()) {
            return Err(ColourError::NotFinite {
                entity,
                what: "spectrum sample",
                value: f64::NAN,
            });
        }
        // Guard: the division below needs a normal, positive peak.
        if peak.is_nan() || peak < f64::MIN_POSITIVE {
            return Err(ColourError::ZeroSpectrum { entity });
        }
        let spectrum = raw.map(|v| v / peak);

        let xyz = spectrum_xyz(&spectrum);
        let total = xyz.x + xyz.y + xyz.z;
        let sample_sum: f64 = spectrum.iter().sum();
        for (quantity, value) in [
            ("luminance Y", xyz.y),
            ("tristimulus sum X+Y+Z", total),
            ("sample sum", sample_sum),
        ] {
            if value.is_nan() || value <= SPECTRUM_TINY {
                return Err(ColourError::Unphysical {
                    entity,
                    quantity,
                    value,
                });
            }
        }
        // Guard: total > SPECTRUM_TINY (checked above).
        let (x, y) = (xyz.x / total, xyz.y / total);
        Ok(Colour {
            spectral: true,
            spectrum,
            x,
            y,
            efficacy: spectrum_efficacy(&spectrum),
        })
    }
}

/// A set of RGB primaries and a white point, as CIE 1931 (x, y) chromaticities.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Primaries {
    /// Chromaticity of the red primary.
    pub red: (f64, f64),
    /// Chromaticity of the green primary.
    pub green: (f64, f64),
    /// Chromaticity of the blue primary.
    pub blue: (f64, f64),
    /// Chromaticity of the white that RGB = (1, 1, 1) represents (at Y = 1).
    pub white: (f64, f64),
}

/// The MGF recipe's "nominal CRT" primaries (also Radiance's), with the equal-energy white
/// x = y = 1/3, not D65 (MGF-NOTES §5.5), so MGF's default grey maps exactly to R = G = B.
///
/// The library's `cvrgb.c` writes the white as (0.3333, 0.3333); the §5.5 matrix is computed
/// from that rounded white and differs from this one by at most 5e-4 per entry
/// ([`MGF_LIBRARY_CRT`] reproduces it).
pub const NOMINAL_CRT: Primaries = Primaries {
    red: (0.640, 0.330),
    green: (0.290, 0.600),
    blue: (0.150, 0.060),
    white: (1.0 / 3.0, 1.0 / 3.0),
};

/// [`NOMINAL_CRT`] with the white rounded to (0.3333, 0.3333) exactly as in the MGF library's
/// `cvrgb.c`; its XYZ→RGB matrix is the one printed in MGF-NOTES §5.5. Grey x = y = 1/3 maps
/// to R = G = B only within 4e-4 relative with it.
pub const MGF_LIBRARY_CRT: Primaries = Primaries {
    white: (0.3333, 0.3333),
    ..NOMINAL_CRT
};

impl Primaries {
    /// The RGB→XYZ matrix (columns = XYZ of the primaries at their white-balanced intensities),
    /// built the standard way (SMPTE RP 177): columns (x/y, 1, z/y) of each primary, scaled so
    /// that RGB (1, 1, 1) maps to the white at Y = 1. Row 1 holds the luminances of the
    /// primaries.
    ///
    /// # Errors
    /// [`ColourError::DegeneratePrimaries`] if a primary or the white has y ≤ 0 or a
    /// non-finite coordinate, or the primaries are (nearly) collinear.
    pub fn rgb_to_xyz(&self) -> Result<DMat3, ColourError> {
        let column = |(x, y): (f64, f64)| {
            // Guard: the divisions below need y > 0.
            if x.is_finite() && y.is_finite() && y > 0.0 {
                Ok(DVec3::new(x / y, 1.0, (1.0 - x - y) / y))
            } else {
                Err(ColourError::DegeneratePrimaries {
                    reason: "a chromaticity has y <= 0 or is not finite",
                })
            }
        };
        let p = DMat3::from_cols(column(self.red)?, column(self.green)?, column(self.blue)?);
        let white = column(self.white)?;
        // Guard: the inverse divides by the determinant; require it clearly non-zero.
        let det = p.determinant();
        if !(det.abs() > 1e-12 && det.is_finite()) {
            return Err(ColourError::DegeneratePrimaries {
                reason: "the primaries are collinear",
            });
        }
        let s = p.inverse() * white;
        Ok(DMat3::from_cols(
            p.x_axis * s.x,
            p.y_axis * s.y,
            p.z_axis * s.z,
        ))
    }

    /// The XYZ→RGB matrix: the inverse of [`Primaries::rgb_to_xyz`].
    ///
    /// # Errors
    /// As [`Primaries::rgb_to_xyz`], and if the white lies on an edge of the primaries'
    /// triangle (a zero scale factor makes the matrix singular).
    pub fn xyz_to_rgb(&self) -> Result<DMat3, ColourError> {
        let m = self.rgb_to_xyz()?;
        // Guard: the inverse divides by the determinant.
        let det = m.determinant();
        if !(det.abs() > 1e-12 && det.is_finite()) {
            return Err(ColourError::DegeneratePrimaries {
                reason: "the white point lies on an edge of the primaries' triangle",
            });
        }
        Ok(m.inverse())
    }
}

/// The §5.5 published XYZ→RGB matrix (of [`MGF_LIBRARY_CRT`]), used only if computing
/// [`NOMINAL_CRT`]'s matrix failed (it cannot; a test checks both against these numbers).
const NOMINAL_CRT_XYZ_TO_RGB_PUBLISHED: [[f64; 3]; 3] = [
    [2.565620, -1.166989, -0.398511],
    [-1.022095, 1.978261, 0.043821],
    [0.074698, -0.251851, 1.176800],
];

/// (XYZ→RGB, RGB→XYZ) for [`NOMINAL_CRT`], computed once.
static NOMINAL_MATRICES: LazyLock<(DMat3, DMat3)> =
    LazyLock::new(
        || match (NOMINAL_CRT.xyz_to_rgb(), NOMINAL_CRT.rgb_to_xyz()) {
            (Ok(to_rgb), Ok(to_xyz)) => (to_rgb, to_xyz),
            _ => {
                let rows = NOMINAL_CRT_XYZ_TO_RGB_PUBLISHED;
                let to_rgb = DMat3::from_cols_array_2d(&rows).transpose();
                (to_rgb, to_rgb.inverse())
            }
        },
    );

/// The XYZ→RGB matrix of [`NOMINAL_CRT`] (rows R, G, B; multiply a column XYZ vector).
/// Approximately `[2.565620 -1.166989 -0.398511; -1.022095 1.978261 0.043821;
/// 0.074698 -0.251851 1.176800]`.
pub fn nominal_crt_xyz_to_rgb() -> DMat3 {
    NOMINAL_MATRICES.0
}

/// The RGB→XYZ matrix of [`NOMINAL_CRT`]; its row 1 gives the primaries' luminances.
pub fn nominal_crt_rgb_to_xyz() -> DMat3 {
    NOMINAL_MATRICES.1
}

/// CIE Y of a linear RGB in the [`NOMINAL_CRT`] primaries: ≈ 0.2651 R + 0.6701 G + 0.0648 B
/// (row 1 of the RGB→XYZ matrix). Same units as the RGB (a reflectance, or W·sr⁻¹·m⁻² times
/// the efficacy convention used). Inverts [`Colour::to_rgb`] when no channel was clamped.
pub fn rgb_luminance(rgb: DVec3) -> f64 {
    nominal_crt_rgb_to_xyz().row(1).dot(rgb)
}

/// Returns `Err(NotFinite)` unless `value` is finite.
fn check_finite(entity: &'static str, what: &'static str, value: f64) -> Result<(), ColourError> {
    if value.is_finite() {
        Ok(())
    } else {
        Err(ColourError::NotFinite {
            entity,
            what,
            value,
        })
    }
}

/// Wavelength of grid point `i`, in nm.
fn grid_wavelength(i: usize) -> f64 {
    WAVELENGTH_MIN_NM + WAVELENGTH_STEP_NM * i as f64
}

/// X, Y, Z of a grid spectrum with the unit-sum colour-matching functions.
fn spectrum_xyz(s: &Spectrum) -> DVec3 {
    let [xn, yn, zn] = &CIE.normalised;
    let dot = |t: &Spectrum| t.iter().zip(s.iter()).map(|(a, b)| a * b).sum::<f64>();
    DVec3::new(dot(xn), dot(yn), dot(zn))
}

/// 683 · Σȳs / Σs in lm/W; 0 when Σs ≤ 0 (callers reject such spectra first).
fn spectrum_efficacy(s: &Spectrum) -> f64 {
    let sum: f64 = s.iter().sum();
    let weighted: f64 = CIE.y_bar.iter().zip(s.iter()).map(|(a, b)| a * b).sum();
    // Guard: the division needs a positive sample sum.
    if sum > 0.0 {
        MAX_LUMINOUS_EFFICACY * weighted / sum
    } else {
        0.0
    }
}

/// The library's spectrum for chromaticity (x, y): x·P_x + y·P_y + (1 − x − y)·P_z, clipped at
/// 0 (not normalised).
fn primaries_spectrum(x: f64, y: f64) -> Spectrum {
    let [px, py, pz] = &CIE.primaries;
    let z = 1.0 - x - y;
    std::array::from_fn(|i| (x * px[i] + y * py[i] + z * pz[i]).max(0.0))
}

/// Spectrum of a chromaticity-defined colour: the library's reconstruction
/// ([`primaries_spectrum`]), with its input corrected by a fixed-point iteration so that the
/// clipped spectrum's own chromaticity matches (x, y). The library's one-shot version is off
/// by up to ~0.02 for warm colours (0.45, 0.41 comes back as 0.474, 0.432) because of the
/// clipping; the correction (at most 256 steps of ~250 flops) reaches 1e-6 or better for the
/// colours of real scenes and otherwise keeps the best iterate, so it is never worse than the
/// library. Chromaticities no non-negative spectrum of this basis can reach (near the primaries
/// of the RGB gamut's corners, e.g. (0.64, 0.33)) keep an error of up to ~0.01.
fn chromaticity_spectrum(x: f64, y: f64) -> Spectrum {
    let mut input = (x, y);
    let mut best = primaries_spectrum(x, y);
    let mut best_err = f64::INFINITY;
    for _ in 0..256 {
        let s = primaries_spectrum(input.0, input.1);
        let xyz = spectrum_xyz(&s);
        let total = xyz.x + xyz.y + xyz.z;
        // Guard: the division below needs a positive tristimulus sum.
        if total.is_nan() || total <= SPECTRUM_TINY {
            break;
        }
        let (gx, gy) = (xyz.x / total, xyz.y / total);
        let err = (gx - x).abs().max((gy - y).abs());
        if err < best_err {
            best = s;
            best_err = err;
        }
        if err < 1e-9 {
            break;
        }
        input = (input.0 + (x - gx), input.1 + (y - gy));
    }
    best
}

/// Linear interpolation at `wl` of samples `vals` at `l0 + k·step` (clamped to the ends).
fn interpolate(vals: &[f64], l0: f64, step: f64, wl: f64) -> f64 {
    let Some(last) = vals.len().checked_sub(1) else {
        return 0.0;
    };
    // Guard: step > 0 (checked by the caller).
    let t = ((wl - l0) / step).clamp(0.0, last as f64);
    let i = (t.floor() as usize).min(last);
    if i == last {
        return vals[last];
    }
    let frac = t - i as f64;
    vals[i] + (vals[i + 1] - vals[i]) * frac
}

/// Mean over [a, b] ∩ [first, last sample] of the piecewise-linear function through `vals`
/// at `l0 + k·step`; the point value at the middle when the intersection is (nearly) empty.
fn band_mean(vals: &[f64], l0: f64, step: f64, a: f64, b: f64) -> f64 {
    let Some(last) = vals.len().checked_sub(1) else {
        return 0.0;
    };
    let lmax = l0 + step * last as f64;
    let (a, b) = (a.max(l0), b.min(lmax));
    if b - a <= WL_EPS || last == 0 {
        return interpolate(vals, l0, step, 0.5 * (a + b));
    }
    // Guard: step > 0 (checked by the caller); casts saturate and the clamps keep the segment
    // indices within 0..last.
    let j0 = (((a - l0) / step).floor().max(0.0) as usize).min(last - 1);
    let j1 = (((b - l0) / step).ceil().max(0.0) as usize).min(last);
    let mut area = 0.0;
    for j in j0..j1 {
        let s0 = l0 + step * j as f64;
        let (p, q) = (a.max(s0), b.min(s0 + step));
        if q > p {
            let f = |u: f64| vals[j] + (vals[j + 1] - vals[j]) * ((u - s0) / step);
            area += (q - p) * 0.5 * (f(p) + f(q));
        }
    }
    // Guard: b − a > WL_EPS (checked above).
    area / (b - a)
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    fn close(a: f64, b: f64, tol: f64) -> bool {
        (a - b).abs() <= tol
    }

    #[test]
    fn default_is_equal_energy_grey_with_table_efficacy() {
        let c = Colour::default();
        assert_eq!(c.xy(), (1.0 / 3.0, 1.0 / 3.0));
        assert!(!c.is_spectral());
        assert!(c.is_grey());
        let ybar_sum: f64 = CIE_Y.iter().map(|&v| f64::from(v) * 1e-4).sum();
        assert!(close(ybar_sum, 10.6856, 1e-9));
        let expected = 683.0 * ybar_sum / 41.0;
        assert!(close(c.efficacy(), expected, 1e-9));
        assert!(close(c.efficacy(), 178.006, 1e-3));
    }

    #[test]
    fn cxy_rejects_values_outside_the_triangle() {
        let e = Colour::from_cxy(-0.1, 0.3).unwrap_err();
        assert!(matches!(e, ColourError::NegativeX { .. }));
        assert!(e.to_string().contains("-0.1"), "{e}");
        let e = Colour::from_cxy(0.3, -0.2).unwrap_err();
        assert!(matches!(e, ColourError::NonPositiveY { .. }));
        assert!(e.to_string().contains("-0.2"), "{e}");
        let e = Colour::from_cxy(0.3, 0.0).unwrap_err();
        assert!(matches!(e, ColourError::NonPositiveY { .. }));
        let e = Colour::from_cxy(0.6, 0.6).unwrap_err();
        assert_eq!(e.to_string(), "cxy: x + y = 1.2 exceeds 1");
        let e = Colour::from_cxy(f64::NAN, 0.3).unwrap_err();
        assert!(matches!(e, ColourError::NotFinite { .. }));
        assert!(e.to_string().starts_with("cxy: x"), "{e}");
        // On the boundary is fine, including decimal rounding.
        assert!(Colour::from_cxy(0.7, 0.3).is_ok());
        assert!(Colour::from_cxy(0.0, 1.0).is_ok());
    }

    #[test]
    fn cxy_keeps_its_chromaticity_and_a_plausible_efficacy() {
        let c = Colour::from_cxy(0.567262, 0.330062).unwrap();
        assert_eq!(c.xy(), (0.567262, 0.330062));
        assert!(!c.is_spectral() && !c.is_grey());
        assert!(c.efficacy() > 0.0 && c.efficacy() < 683.0);
        // Grey by xy gives (nearly) the flat spectrum and its efficacy.
        let g = Colour::from_cxy(1.0 / 3.0, 1.0 / 3.0).unwrap();
        assert!(g.is_grey());
        assert!(close(g.efficacy(), 178.006, 0.1), "{}", g.efficacy());
        assert!(g.spectrum().iter().all(|&s| s > 0.999));
    }

    #[test]
    fn chromaticity_spectrum_reproduces_its_chromaticity() {
        for (x, y) in [
            (0.4, 0.4),
            (0.3, 0.3),
            (0.45, 0.41),
            (0.567262, 0.330062),
            (0.3, 0.6),
        ] {
            let c = Colour::from_cxy(x, y).unwrap();
            let xyz = spectrum_xyz(c.spectrum());
            let t = xyz.x + xyz.y + xyz.z;
            assert!(
                close(xyz.x / t, x, 1e-6) && close(xyz.y / t, y, 1e-6),
                "{x} {y}"
            );
        }
    }

    #[test]
    fn flat_cspec_is_equal_energy_grey() {
        let c = Colour::from_cspec(380.0, 780.0, &[0.5; 41]).unwrap();
        assert!(c.is_spectral() && c.is_grey());
        let (x, y) = c.xy();
        assert!(close(x, 1.0 / 3.0, 1e-12) && close(y, 1.0 / 3.0, 1e-12));
        assert!(close(c.efficacy(), 178.006, 1e-3));
        assert!(c.spectrum().iter().all(|&s| close(s, 1.0, 1e-12)));
        // Two samples spanning the range interpolate to the same flat spectrum.
        let c2 = Colour::from_cspec(380.0, 780.0, &[3.0, 3.0]).unwrap();
        assert_eq!(c2.spectrum(), c.spectrum());
    }

    #[test]
    fn cspec_interpolates_coarse_samples() {
        // 20 nm spacing: odd grid points are midpoints.
        let samples: Vec<f64> = (0..21).map(|k| f64::from(k) + 1.0).collect();
        let c = Colour::from_cspec(380.0, 780.0, &samples).unwrap();
        let s = c.spectrum();
        for (i, &v) in s.iter().enumerate() {
            let expected = (i as f64 / 2.0 + 1.0) / 21.0;
            assert!(close(v, expected, 1e-12), "{i}: {v} vs {expected}");
        }
        // Off-grid start: 385..785 at 20 nm; 785 is dropped and 380 lies before the data.
        let c = Colour::from_cspec(385.0, 785.0, &samples).unwrap();
        let s = c.spectrum();
        assert_eq!(s[0], 0.0);
        // 390 nm lies a quarter of the way from 385 (1) to 405 (2); the peak is at 760 nm,
        // three quarters of the way from 745 (19) to 765 (20).
        assert!(close(s[1], 1.25 / 19.75, 1e-12), "{}", s[1]);
        // 760 nm lies three quarters of the way from 745 (19) to 765 (20); 770 and 780 nm lie
        // beyond the last kept sample.
        assert!(close(s[38], 1.0, 1e-12), "{}", s[38]);
        assert_eq!((s[39], s[40]), (0.0, 0.0));
    }

    #[test]
    fn cspec_box_averages_fine_samples() {
        // 5 nm data alternating 1 (on the grid) and 0 (between): every band mean is 1/2, also
        // at the clipped ends, so the spectrum is flat.
        let alternating: Vec<f64> = (0..81)
            .map(|k| if k % 2 == 0 { 1.0 } else { 0.0 })
            .collect();
        let c = Colour::from_cspec(380.0, 780.0, &alternating).unwrap();
        assert!(
            c.spectrum().iter().all(|&s| close(s, 1.0, 1e-12)),
            "{:?}",
            c.spectrum()
        );
        assert!(c.is_grey());
        // A linear ramp is reproduced exactly in the interior (the 5 nm triangle weights).
        let ramp: Vec<f64> = (0..81).map(|k| 100.0 + 5.0 * f64::from(k)).collect();
        let c = Colour::from_cspec(380.0, 780.0, &ramp).unwrap();
        let peak = 497.5; // band mean over [775, 780]: the ramp at 777.5 nm
        for i in 1..40 {
            let expected = (100.0 + 10.0 * i as f64) / peak;
            assert!(close(c.spectrum()[i], expected, 1e-12), "{i}");
        }
        // Ends: half bands [380, 385] and [775, 780].
        assert!(close(c.spectrum()[0], 102.5 / peak, 1e-12));
        assert!(close(c.spectrum()[40], 1.0, 1e-12));
        // A single spike at 5 nm resolution lands, quartered, on its grid point.
        let mut spike = vec![0.0; 81];
        spike[40] = 8.0; // 580 nm
        let c = Colour::from_cspec(380.0, 780.0, &spike).unwrap();
        let expected: Vec<f64> = (0..41).map(|i| if i == 20 { 1.0 } else { 0.0 }).collect();
        assert_eq!(c.spectrum().to_vec(), expected);
    }

    #[test]
    fn cspec_errors_name_the_problem() {
        let e = Colour::from_cspec(380.0, 780.0, &[1.0]).unwrap_err();
        assert_eq!(e.to_string(), "cspec: needs at least 2 samples, got 1");
        let e = Colour::from_cspec(500.0, 400.0, &[1.0, 1.0]).unwrap_err();
        assert!(matches!(e, ColourError::EmptyRange { .. }));
        assert!(e.to_string().contains("400"), "{e}");
        let e = Colour::from_cspec(300.0, 380.0, &[1.0, 1.0]).unwrap_err();
        assert!(matches!(e, ColourError::OutsideVisible { .. }));
        let e = Colour::from_cspec(780.0, 900.0, &[1.0, 1.0]).unwrap_err();
        assert!(matches!(e, ColourError::OutsideVisible { .. }));
        let e = Colour::from_cspec(379.0, 781.0, &[1.0, 1.0]).unwrap_err();
        assert!(matches!(e, ColourError::OutsideVisible { .. }), "{e}");
        let e = Colour::from_cspec(380.0, 780.0, &[0.0; 5]).unwrap_err();
        assert_eq!(e, ColourError::ZeroSpectrum { entity: "cspec" });
        let e = Colour::from_cspec(380.0, 780.0, &[1.0, f64::INFINITY]).unwrap_err();
        assert!(matches!(e, ColourError::NotFinite { .. }));
        // Energy only at 780 nm, where all three CIE curves vanish.
        let e = Colour::from_cspec(770.0, 780.0, &[0.0, 1.0]).unwrap_err();
        assert!(matches!(e, ColourError::Unphysical { .. }), "{e}");
        // Grid-free range: nothing lands on the 10 nm grid.
        let e = Colour::from_cspec(501.0, 502.0, &[1.0, 1.0]).unwrap_err();
        assert!(matches!(e, ColourError::ZeroSpectrum { .. }));
    }

    #[test]
    fn cspec_allows_negative_samples() {
        let c = Colour::from_cspec(380.0, 780.0, &[1.0, 1.0, -0.2, 1.0, 1.0]).unwrap();
        assert!(c.spectrum().iter().any(|&s| s < 0.0));
        assert!(c.xy().1 > 0.0 && c.efficacy() > 0.0);
    }

    #[test]
    fn cct_follows_the_planckian_locus() {
        // Textbook Planckian chromaticities (CIE 1931 2°): 6500 K (0.3135, 0.3236),
        // 2856 K = illuminant A (0.4476, 0.4074).
        for (t, x0, y0) in [(6500.0, 0.3135, 0.3237), (2856.0, 0.4476, 0.4074)] {
            let c = Colour::from_cct(t).unwrap();
            let (x, y) = c.xy();
            assert!(
                close(x, x0, 0.003) && close(y, y0, 0.003),
                "{t} K: ({x}, {y})"
            );
            assert!(c.is_spectral());
            assert!(close(
                c.spectrum().iter().copied().fold(0.0, f64::max),
                1.0,
                1e-12
            ));
        }
        let e = Colour::from_cct(999.0).unwrap_err();
        assert_eq!(e.to_string(), "cct: temperature 999 K is below 1000 K");
        assert!(matches!(
            Colour::from_cct(f64::NAN).unwrap_err(),
            ColourError::NotFinite { .. }
        ));
        // Extreme but finite temperatures stay finite (Rayleigh-Jeans limit is bluish).
        let hot = Colour::from_cct(f64::MAX).unwrap();
        assert!(hot.xy().0.is_finite() && hot.xy().0 < 0.3);
        assert!(Colour::from_cct(1000.0).is_ok());
    }

    #[test]
    fn cmix_of_chromaticities_follows_the_formula() {
        let a = Colour::from_cxy(0.6, 0.3).unwrap();
        let b = Colour::from_cxy(0.2, 0.5).unwrap();
        let m = Colour::mix(&[(1.0, &a), (2.0, &b)]).unwrap();
        let d = 1.0 / 0.3 + 2.0 / 0.5;
        let x = (0.6 / 0.3 + 2.0 * 0.2 / 0.5) / d;
        let y = 3.0 / d;
        assert!(
            close(m.xy().0, x, 1e-12) && close(m.xy().1, y, 1e-12),
            "{:?}",
            m.xy()
        );
        assert!(!m.is_spectral());
        // Only ratios matter.
        let m2 = Colour::mix(&[(10.0, &a), (20.0, &b)]).unwrap();
        assert!(close(m2.xy().0, x, 1e-12));
        // Three ingredients.
        let g = Colour::default();
        assert!(Colour::mix(&[(1.0, &a), (1.0, &b), (1.0, &g)]).is_ok());
    }

    #[test]
    fn cmix_with_a_spectral_ingredient_mixes_spectra() {
        let a = Colour::from_cct(2856.0).unwrap();
        let b = Colour::from_cspec(380.0, 780.0, &[1.0, 1.0]).unwrap();
        let m = Colour::mix(&[(1.0, &a), (3.0, &b)]).unwrap();
        assert!(m.is_spectral());
        // Spectral mixing is linear in XYZ, so the luminance-weighted formula holds exactly.
        let ((xa, ya), (xb, yb)) = (a.xy(), b.xy());
        let d = 1.0 / ya + 3.0 / yb;
        let x = (xa / ya + 3.0 * xb / yb) / d;
        let y = 4.0 / d;
        assert!(
            close(m.xy().0, x, 1e-9) && close(m.xy().1, y, 1e-9),
            "{:?}",
            m.xy()
        );
        // A chromaticity ingredient is converted to its spectrum.
        let c = Colour::from_cxy(0.3, 0.6).unwrap();
        let m = Colour::mix(&[(1.0, &a), (1.0, &c)]).unwrap();
        assert!(m.is_spectral());
        let (x, y) = m.xy();
        assert!(x > 0.3 && x < xa && y > ya && y < 0.6, "({x}, {y})");
    }

    #[test]
    fn cmix_errors_name_the_problem() {
        let a = Colour::from_cxy(0.6, 0.3).unwrap();
        let b = Colour::from_cxy(0.2, 0.5).unwrap();
        let e = Colour::mix(&[(1.0, &a)]).unwrap_err();
        assert_eq!(
            e.to_string(),
            "cmix: needs at least 2 (weight, colour) pairs, got 1"
        );
        let e = Colour::mix(&[(1.0, &a), (-1.0, &b)]).unwrap_err();
        assert_eq!(e.to_string(), "cmix: total weight 0 must be positive");
        let e = Colour::mix(&[(f64::NAN, &a), (1.0, &b)]).unwrap_err();
        assert!(matches!(e, ColourError::NotFinite { .. }));
        // Negative weights may leave the triangle.
        let e = Colour::mix(&[(3.0, &a), (-2.0, &b)]).unwrap_err();
        assert!(matches!(e, ColourError::MixOutOfGamut { .. }), "{e}");
    }

    #[test]
    fn nominal_crt_matrix_matches_the_notes() {
        // The library's rounded white reproduces the published matrix to 1e-5 ...
        let library = MGF_LIBRARY_CRT.xyz_to_rgb().unwrap();
        for (r, row) in NOMINAL_CRT_XYZ_TO_RGB_PUBLISHED.iter().enumerate() {
            for (c, &v) in row.iter().enumerate() {
                let m = library.row(r)[c];
                assert!(close(m, v, 1e-5), "[{r}][{c}] {m} vs {v}");
            }
        }
        // ... and the exact equal-energy white, which we use, stays within 5e-4 of it.
        let m = nominal_crt_xyz_to_rgb();
        assert_eq!(m, NOMINAL_CRT.xyz_to_rgb().unwrap());
        for (r, row) in NOMINAL_CRT_XYZ_TO_RGB_PUBLISHED.iter().enumerate() {
            for (c, &v) in row.iter().enumerate() {
                assert!(
                    close(m.row(r)[c], v, 5e-4),
                    "[{r}][{c}] {} vs {v}",
                    m.row(r)[c]
                );
            }
        }
        // Equal-energy white maps to RGB (1, 1, 1).
        let w = m * DVec3::ONE;
        assert!((w - DVec3::ONE).abs().max_element() < 1e-12, "{w}");
        let lum = nominal_crt_rgb_to_xyz().row(1);
        assert!(close(lum.x, 0.2651, 1e-4) && close(lum.y, 0.6701, 1e-4));
        assert!(close(lum.z, 0.0648, 1e-4));
        assert!(close(lum.x + lum.y + lum.z, 1.0, 1e-12));
        let bad = Primaries {
            green: (0.395, 0.195),
            ..NOMINAL_CRT
        };
        assert!(bad.rgb_to_xyz().is_err());
        let bad = Primaries {
            white: (0.3, 0.0),
            ..NOMINAL_CRT
        };
        assert!(bad.xyz_to_rgb().is_err());
    }

    #[test]
    fn grey_maps_to_equal_rgb() {
        let rgb = Colour::default().to_rgb(0.5);
        for c in rgb.to_array() {
            assert!(close(c, 0.5, 1e-4), "{rgb}");
        }
        assert!(close(rgb_luminance(rgb), 0.5, 1e-12));
        assert_eq!(Colour::default().to_rgb(0.0), DVec3::ZERO);
        assert_eq!(Colour::default().to_rgb(-1.0), DVec3::ZERO);
        assert_eq!(Colour::default().to_rgb(f64::NAN), DVec3::ZERO);
    }

    #[test]
    fn cornell_box_colours_keep_their_luminance() {
        // (x, y, Y) of the Cornell box materials and its light.
        let cases = [
            (0.567262, 0.330062, 0.182827), // red wall
            (0.309001, 0.534633, 0.146141), // green wall
            (0.340297, 0.339612, 0.486888), // white surfaces
            (0.416, 0.392, 1.0),            // warm light
        ];
        for (x, y, value_y) in cases {
            let rgb = Colour::from_cxy(x, y).unwrap().to_rgb(value_y);
            assert!(rgb.is_finite() && rgb.min_element() >= 0.0, "{rgb}");
            if rgb.min_element() > 0.0 {
                let lum = rgb_luminance(rgb);
                assert!(close(lum, value_y, 1e-3 * value_y), "{x} {y}: {lum}");
            }
        }
        let red = Colour::from_cxy(0.567262, 0.330062)
            .unwrap()
            .to_rgb(0.182827);
        assert!(
            red.min_element() > 0.0,
            "the red wall is inside the gamut: {red}"
        );
        assert!(red.x > red.y && red.x > red.z);
    }

    #[test]
    fn emission_radiance_uses_179_lumens_per_watt() {
        let ed = 87712.0; // the DOC's 1600 lm bulb
        let rgb = Colour::default().to_rgb(ed / (std::f64::consts::PI * RADIANCE_EFFICACY));
        let expected = ed / (std::f64::consts::PI * 179.0);
        assert!(close(rgb.x, expected, 1e-4 * expected));
    }

    fn valid_xy() -> impl Strategy<Value = (f64, f64)> {
        (
            0.0..=1.0f64,
            0.0..=1.0f64,
            prop_oneof![Just(1.0), 1e-300..1.0f64],
        )
            .prop_filter_map("y must be positive", |(x, t, shrink)| {
                let y = t * (1.0 - x) * shrink;
                (y > 0.0).then_some((x, y))
            })
    }

    proptest! {
        #[test]
        fn to_rgb_is_finite_and_nonnegative(
            (x, y) in valid_xy(),
            value_y in prop_oneof![0.0..1e6f64, 0.0..f64::MAX],
        ) {
            let c = Colour::from_cxy(x, y).unwrap();
            let rgb = c.to_rgb(value_y);
            prop_assert!(rgb.is_finite(), "{rgb}");
            prop_assert!(rgb.min_element() >= 0.0, "{rgb}");
            prop_assert!(c.efficacy().is_finite() && c.efficacy() > 0.0);
        }

        #[test]
        fn cspec_never_panics_and_keeps_invariants(
            lo in 300.0..800.0f64,
            span in 0.001..600.0f64,
            samples in proptest::collection::vec(-1.0..1.0f64, 2..200),
        ) {
            if let Ok(c) = Colour::from_cspec(lo, lo + span, &samples) {
                let (x, y) = c.xy();
                prop_assert!(x.is_finite() && y > 0.0 && y.is_finite());
                prop_assert!(c.efficacy().is_finite() && c.efficacy() > 0.0);
                prop_assert!(c.to_rgb(1.0).is_finite());
            }
        }
    }
}
