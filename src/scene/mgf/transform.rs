//! MGF transforms: the argument list of `xf` (and of `i file args`), its expansion into array
//! instances, and the affine map applied to geometry (MGF-NOTES §7).
//!
//! Only rigid motions, uniform scaling and mirrors exist in MGF, so every [`Transform`] is
//! `p ↦ s·Q·p + t` with `s > 0` and `Q` orthogonal (det ±1). That is what lets normals be
//! transformed like directions and radii be multiplied by `s`.
//!
//! How the MGF reader uses this module:
//!
//! * `xf args` → [`parse_xf`]; bare `xf` pops. Nesting: an inner `xf` acts on the geometry
//!   **before** the enclosing ones, so the total is `inner.then(&outer_total)` (§7.2).
//! * Arrays (`-a N`): the body between `xf` and its closing `xf` is read once per
//!   [`XfInstance`], with that instance's transform and with the object name
//!   [`XfInstance::name`] (`a2`, `a1.3`) pushed, as the reference parser does (§7.4). Refuse
//!   absurd arrays with [`XfSpec::instance_count`] or [`XfSpec::try_instances`] first.
//! * Points: [`Transform::point`]. Normals and axis directions (vertex normals, the centre
//!   normal of `ring`/`torus`): [`Transform::direction`]. Radii and lengths (`sph`, `cyl`,
//!   `cone`, `ring`, `torus` radii, `prism` length): [`Transform::length`] (sign kept).
//! * Handedness: when [`Transform::reverses`] is true (an odd number of mirrors, or a negative
//!   `-s`), emit the vertices of every polygon (`f`, each contour of `fh`, the given face of
//!   `prism`) in **reverse order**, then apply the entity's usual right-hand rules as if
//!   nothing were mirrored. This keeps front faces front (as `mgf2rad` does) and also makes a
//!   `prism` extrude to the correct side. Spheres, cylinders, cones, rings and tori need no
//!   change: their orientation comes from radii signs and transformed normals.

use glam::{DAffine3, DMat3, DVec3};
use thiserror::Error;

/// Most array dimensions (`-a`) one argument list may have (LIB `XF_MAXDIM`).
pub const MAX_ARRAY_DIMENSIONS: usize = 8;

/// Cap on the number of instances [`XfSpec::instances`] materialises (about 15 MB of
/// [`XfInstance`]s). Use [`XfSpec::try_instances`] to choose another cap and get an error.
pub const DEFAULT_MAX_INSTANCES: usize = 100_000;

/// Largest scale factor or translation (metres) a transform may reach, and the reciprocal of
/// the smallest scale factor; beyond this, composed geometry would overflow `f64`.
pub const MAGNITUDE_LIMIT: f64 = 1e300;

/// A coordinate axis, for rotations and mirrors.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Axis {
    /// The x axis.
    X,
    /// The y axis.
    Y,
    /// The z axis.
    Z,
}

/// An MGF transform: `p ↦ s·Q·p + t` with uniform scale `s > 0` and orthogonal `Q`.
///
/// Invariant kept by every constructor and by [`parse_xf`]: `scale` is finite, positive and
/// equals the scale of the linear part (`|det|^(1/3)`); `reverses` is `det < 0`. [`then`]
/// and [`repeated`] of huge transforms can overflow; check [`is_finite`] after composing
/// transforms that did not come from one [`XfSpec`].
///
/// [`then`]: Transform::then
/// [`repeated`]: Transform::repeated
/// [`is_finite`]: Transform::is_finite
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Transform {
    /// The affine map (column vectors: `p' = matrix3 · p + translation`), metres.
    affine: DAffine3,
    /// Accumulated |scale| (dimensionless, > 0).
    scale: f64,
    /// True when handedness flips (det < 0): polygon windings must be reversed.
    reverses: bool,
}

impl Default for Transform {
    /// The identity.
    fn default() -> Self {
        Transform::IDENTITY
    }
}

impl Transform {
    /// The identity transform.
    pub const IDENTITY: Transform = Transform {
        affine: DAffine3::IDENTITY,
        scale: 1.0,
        reverses: false,
    };

    /// The identity transform.
    pub fn identity() -> Transform {
        Transform::IDENTITY
    }

    /// `-t dx dy dz`: translation by `offset` (metres).
    pub fn translation(offset: DVec3) -> Transform {
        Transform {
            affine: DAffine3::from_translation(offset),
            ..Transform::IDENTITY
        }
    }

    /// `-rx/-ry/-rz degrees`: rotation about `axis` through the origin, counter-clockwise
    /// looking from the positive axis toward the origin (right-hand rule). Multiples of 90° are
    /// exact (no `cos(π/2) ≈ 6e-17` residue).
    pub fn rotation(axis: Axis, degrees: f64) -> Transform {
        let (s, c) = sin_cos_degrees(degrees);
        let m = match axis {
            Axis::X => DMat3::from_cols(DVec3::X, DVec3::new(0.0, c, s), DVec3::new(0.0, -s, c)),
            Axis::Y => DMat3::from_cols(DVec3::new(c, 0.0, -s), DVec3::Y, DVec3::new(s, 0.0, c)),
            Axis::Z => DMat3::from_cols(DVec3::new(c, s, 0.0), DVec3::new(-s, c, 0.0), DVec3::Z),
        };
        Transform {
            affine: DAffine3::from_mat3(m),
            ..Transform::IDENTITY
        }
    }

    /// `-s factor`: uniform scaling about the origin. A negative factor is a mirror through the
    /// origin: scale `|factor|` and [`reverses`](Transform::reverses).
    ///
    /// Returns `None` when `factor` is 0, NaN, infinite, or its magnitude is outside
    /// [1/[`MAGNITUDE_LIMIT`], [`MAGNITUDE_LIMIT`]].
    pub fn uniform_scale(factor: f64) -> Option<Transform> {
        let magnitude = factor.abs();
        if !(magnitude.is_finite()
            && (1.0 / MAGNITUDE_LIMIT..=MAGNITUDE_LIMIT).contains(&magnitude))
        {
            return None;
        }
        Some(Transform {
            affine: DAffine3::from_mat3(DMat3::from_diagonal(DVec3::splat(factor))),
            scale: magnitude,
            reverses: factor < 0.0,
        })
    }

    /// `-mx/-my/-mz`: mirror in the plane perpendicular to `axis` (negates that coordinate);
    /// always [`reverses`](Transform::reverses).
    pub fn mirror(axis: Axis) -> Transform {
        let d = match axis {
            Axis::X => DVec3::new(-1.0, 1.0, 1.0),
            Axis::Y => DVec3::new(1.0, -1.0, 1.0),
            Axis::Z => DVec3::new(1.0, 1.0, -1.0),
        };
        Transform {
            affine: DAffine3::from_mat3(DMat3::from_diagonal(d)),
            scale: 1.0,
            reverses: true,
        }
    }

    /// The affine map (column-vector convention, metres).
    pub fn affine(&self) -> DAffine3 {
        self.affine
    }

    /// The accumulated uniform |scale| (dimensionless, > 0).
    pub fn scale(&self) -> f64 {
        self.scale
    }

    /// True when the transform flips handedness (odd number of mirrors / negative `-s`): emit
    /// polygon vertices in reverse order to keep front faces front.
    pub fn reverses(&self) -> bool {
        self.reverses
    }

    /// True when every number of the transform is finite.
    pub fn is_finite(&self) -> bool {
        self.affine.is_finite() && self.scale.is_finite()
    }

    /// Transforms a point (metres): full affine map, translation included.
    pub fn point(&self, p: DVec3) -> DVec3 {
        self.affine.transform_point3(p)
    }

    /// Transforms a direction or a normal: the rotation/mirror part only (translation ignored,
    /// scale divided out), so unit vectors stay unit. For these maps (orthogonal times a
    /// uniform scale) normals transform exactly like directions; with
    /// [`reverses`](Transform::reverses), reverse polygon windings so that winding normals agree.
    pub fn direction(&self, d: DVec3) -> DVec3 {
        // Guard: scale > 0 and finite is an invariant; should it fail (overflowed
        // composition), the scale is left in rather than dividing by 0 or ∞.
        let inv_scale = if self.scale.is_normal() && self.scale > 0.0 {
            1.0 / self.scale
        } else {
            1.0
        };
        self.affine.transform_vector3(d) * inv_scale
    }

    /// Transforms a length or radius (metres): multiplied by [`scale`](Transform::scale); the
    /// sign (inward-facing primitives) is kept.
    pub fn length(&self, l: f64) -> f64 {
        l * self.scale
    }

    /// Composition: `self` first, then `outer`. MGF nesting: an inner `xf` applies before the
    /// enclosing ones, so the total transform of a nested list is `inner.then(&outer)`.
    pub fn then(&self, outer: &Transform) -> Transform {
        Transform {
            affine: outer.affine * self.affine,
            scale: self.scale * outer.scale,
            reverses: self.reverses != outer.reverses,
        }
    }

    /// `self` applied `n` times in succession (`n = 0` is the identity), by repeated squaring
    /// (O(log n) products, so `-i 1000000` is cheap).
    pub fn repeated(&self, n: u64) -> Transform {
        let mut result = Transform::IDENTITY;
        let mut base = *self;
        let mut n = n;
        while n > 0 {
            if n & 1 == 1 {
                result = result.then(&base);
            }
            n >>= 1;
            if n > 0 {
                base = base.then(&base);
            }
        }
        result
    }
}

/// How many times a group of arguments of an `xf` list is applied.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Repeat {
    /// A fixed number of times: 1 for the arguments before the first `-i`/`-a`, N for `-i N`
    /// (0 drops the group).
    Times(u64),
    /// An array dimension `-a N` (N ≥ 1): instance k of this dimension applies the group k
    /// times, k = 0 … N−1.
    Array(u64),
}

/// One group of an `xf` list: the flags between two `-i`/`-a` (or the list's ends), composed
/// in written order.
#[derive(Clone, Debug, PartialEq)]
pub struct XfGroup {
    /// How often the group applies.
    pub repeat: Repeat,
    /// The group's flags composed in written order (first flag applied first).
    pub transform: Transform,
}

/// A parsed `xf` argument list: groups applied in written order — the leading flags once,
/// each `-i N` group N times, each `-a N` group k times for array index k.
#[derive(Clone, Debug, PartialEq)]
pub struct XfSpec {
    /// The groups in written order; the first is the (possibly empty) leading group.
    groups: Vec<XfGroup>,
    /// Index in the argument list of a `-s 0` that stopped parsing, if any.
    stopped_at: Option<usize>,
}

/// One array instance: its transform and the object name the reference parser pushes for it.
#[derive(Clone, Debug, PartialEq)]
pub struct XfInstance {
    /// The instance's transform (not yet composed with any enclosing `xf`).
    pub transform: Transform,
    /// `"a"` followed by the indices joined with `.` (`a2`, `a1.3`); empty without arrays.
    pub name: String,
}

/// Why an `xf` argument list was rejected. Every message names the flag and the offending
/// token.
#[derive(Clone, Debug, PartialEq, Error)]
pub enum TransformError {
    /// A token that is not one of the transform flags.
    #[error("xf: unknown flag '{token}'")]
    UnknownFlag {
        /// The offending token.
        token: String,
    },
    /// The list ended, or another flag started, before all of a flag's arguments.
    #[error("xf {flag}: expects {expected} argument(s), found {found}{}", next_token(.next))]
    MissingArgument {
        /// The flag.
        flag: &'static str,
        /// How many arguments it takes.
        expected: usize,
        /// How many were present.
        found: usize,
        /// The flag-like token found instead, if any.
        next: Option<String>,
    },
    /// An argument that is not a decimal number.
    #[error("xf {flag}: argument '{token}' is not a number")]
    NotANumber {
        /// The flag.
        flag: &'static str,
        /// The offending token.
        token: String,
    },
    /// A NaN or infinite argument (`nan`, `inf`, `1e999`).
    #[error("xf {flag}: argument '{token}' is not finite")]
    NotFinite {
        /// The flag.
        flag: &'static str,
        /// The offending token.
        token: String,
    },
    /// A count (`-i`, `-a`) that is a number but not an integer.
    #[error("xf {flag}: count '{token}' is not an integer")]
    NotAnInteger {
        /// The flag.
        flag: &'static str,
        /// The offending token.
        token: String,
    },
    /// A negative count.
    #[error("xf {flag}: count '{token}' is negative")]
    NegativeCount {
        /// The flag.
        flag: &'static str,
        /// The offending token.
        token: String,
    },
    /// A count larger than `u64::MAX`.
    #[error("xf {flag}: count '{token}' is too large")]
    CountTooLarge {
        /// The flag.
        flag: &'static str,
        /// The offending token.
        token: String,
    },
    /// `-a 0`: an array needs at least one instance.
    #[error("xf -a: array count '{token}' must be at least 1")]
    ZeroArrayCount {
        /// The offending token.
        token: String,
    },
    /// More than [`MAX_ARRAY_DIMENSIONS`] `-a` flags.
    #[error("xf -a: more than 8 array dimensions (at '-a {token}')")]
    TooManyDimensions {
        /// The count token of the ninth `-a`.
        token: String,
    },
    /// RenderPark's non-standard `-sx/-sy/-sz`: parsed, but refused, because curved
    /// primitives (spheres, cylinders, rings, tori) cannot follow non-uniform scaling.
    #[error(
        "xf {flag} {token}: non-uniform scaling is not supported (curved primitives cannot follow it)"
    )]
    NonUniformScale {
        /// The flag.
        flag: &'static str,
        /// Its factor token.
        token: String,
    },
    /// The transform (or its repetition) would scale or move geometry beyond
    /// [`MAGNITUDE_LIMIT`] (or scale it below its reciprocal).
    #[error("xf {flag} {token}: the transform would exceed the floating-point range (1e300)")]
    OutOfRange {
        /// The flag whose application (or whose group's repetition) overflows.
        flag: &'static str,
        /// Its argument (or count) token.
        token: String,
    },
    /// An array with more instances than the caller's cap.
    #[error("xf -a: the array has {count} instances, more than the limit of {max}")]
    TooManyInstances {
        /// Product of the array counts (saturated at `u64::MAX`).
        count: u64,
        /// The cap.
        max: usize,
    },
}

/// Formats the optional flag-like token of [`TransformError::MissingArgument`].
fn next_token(next: &Option<String>) -> String {
    match next {
        Some(t) => format!(" (next token '{t}' is a flag)"),
        None => String::new(),
    }
}

/// Parses an `xf` (or `i file …`) argument list, flags in written order (first applied
/// first): `-t dx dy dz`, `-rx/-ry/-rz degrees`, `-s f`, `-mx/-my/-mz`, `-i N`, `-a N`
/// (MGF-NOTES §7.1). An empty list is the identity.
///
/// `-s 0` stops parsing, as in the reference `xf()`: the flags before it are kept and the
/// rest of the list is ignored; [`XfSpec::stopped_at`] reports where. (The reference parser
/// then rejects the `xf` line with "argument type error" because not every argument was
/// consumed; the caller decides whether to warn or fail.)
///
/// # Errors
/// See [`TransformError`]: an unknown flag; a missing, non-numeric, NaN or infinite argument;
/// a count that is negative, not an integer, too large, or 0 for `-a`; more than 8 `-a`;
/// `-sx/-sy/-sz` ([`TransformError::NonUniformScale`]); and a transform whose scale or
/// translation (over all repetitions) would exceed [`MAGNITUDE_LIMIT`].
pub fn parse_xf(args: &[&str]) -> Result<XfSpec, TransformError> {
    let mut groups = Vec::new();
    let mut current = GroupBuilder::new(Repeat::Times(1), "xf", String::new());
    let mut dimensions = 0;
    let mut stopped_at = None;
    let mut i = 0;
    while i < args.len() {
        let token = args[i];
        let step = match token {
            "-t" => {
                let [dx, dy, dz] = numbers::<3>("-t", args, i)?;
                let token = args[i + 1..i + 4].join(" ");
                current.apply("-t", &token, Transform::translation(DVec3::new(dx, dy, dz)))?;
                4
            }
            "-rx" | "-ry" | "-rz" => {
                let (flag, axis) = match token {
                    "-rx" => ("-rx", Axis::X),
                    "-ry" => ("-ry", Axis::Y),
                    _ => ("-rz", Axis::Z),
                };
                let [degrees] = numbers::<1>(flag, args, i)?;
                current.apply(flag, args[i + 1], Transform::rotation(axis, degrees))?;
                2
            }
            "-s" => {
                let [factor] = numbers::<1>("-s", args, i)?;
                if factor == 0.0 {
                    stopped_at = Some(i);
                    break;
                }
                let scale =
                    Transform::uniform_scale(factor).ok_or_else(|| TransformError::OutOfRange {
                        flag: "-s",
                        token: args[i + 1].to_string(),
                    })?;
                current.apply("-s", args[i + 1], scale)?;
                2
            }
            "-mx" | "-my" | "-mz" => {
                let (flag, axis) = match token {
                    "-mx" => ("-mx", Axis::X),
                    "-my" => ("-my", Axis::Y),
                    _ => ("-mz", Axis::Z),
                };
                current.apply(flag, "", Transform::mirror(axis))?;
                1
            }
            "-i" => {
                let n = count("-i", args, i)?;
                groups.push(current.finish());
                current = GroupBuilder::new(Repeat::Times(n), "-i", args[i + 1].to_string());
                2
            }
            "-a" => {
                let n = count("-a", args, i)?;
                if n == 0 {
                    return Err(TransformError::ZeroArrayCount {
                        token: args[i + 1].to_string(),
                    });
                }
                dimensions += 1;
                if dimensions > MAX_ARRAY_DIMENSIONS {
                    return Err(TransformError::TooManyDimensions {
                        token: args[i + 1].to_string(),
                    });
                }
                groups.push(current.finish());
                current = GroupBuilder::new(Repeat::Array(n), "-a", args[i + 1].to_string());
                2
            }
            "-sx" | "-sy" | "-sz" => {
                let flag = match token {
                    "-sx" => "-sx",
                    "-sy" => "-sy",
                    _ => "-sz",
                };
                numbers::<1>(flag, args, i)?;
                return Err(TransformError::NonUniformScale {
                    flag,
                    token: args[i + 1].to_string(),
                });
            }
            _ => {
                return Err(TransformError::UnknownFlag {
                    token: token.to_string(),
                });
            }
        };
        i += step;
    }
    groups.push(current.finish());
    check_magnitudes(&groups)?;
    Ok(XfSpec {
        groups: groups.into_iter().map(XfGroup::from).collect(),
        stopped_at,
    })
}

impl XfSpec {
    /// The groups in written order (the first is the leading group, `Repeat::Times(1)`).
    pub fn groups(&self) -> &[XfGroup] {
        &self.groups
    }

    /// Index in the argument list of the `-s 0` that stopped parsing, if any; the arguments
    /// from there on were ignored.
    pub fn stopped_at(&self) -> Option<usize> {
        self.stopped_at
    }

    /// True when the list has at least one `-a`.
    pub fn is_array(&self) -> bool {
        self.groups
            .iter()
            .any(|g| matches!(g.repeat, Repeat::Array(_)))
    }

    /// The counts of the array dimensions, in written order (empty without `-a`).
    pub fn dimensions(&self) -> Vec<u64> {
        self.groups
            .iter()
            .filter_map(|g| match g.repeat {
                Repeat::Array(n) => Some(n),
                Repeat::Times(_) => None,
            })
            .collect()
    }

    /// Number of instances: the product of the array counts (1 without arrays), saturated at
    /// `u64::MAX`. Check it before expanding.
    pub fn instance_count(&self) -> u64 {
        self.dimensions()
            .iter()
            .try_fold(1u64, |acc, &n| acc.checked_mul(n))
            .unwrap_or(u64::MAX)
    }

    /// The transform of the first instance (all array indices 0); for a list without `-a`,
    /// the list's only transform.
    pub fn transform(&self) -> Transform {
        let zeros = vec![0; self.dimensions().len()];
        self.compose(&zeros)
    }

    /// The instance with array indices `indices` (one per dimension, each below its count), or
    /// `None` if the indices do not fit the dimensions.
    pub fn instance(&self, indices: &[u64]) -> Option<XfInstance> {
        let dims = self.dimensions();
        if indices.len() != dims.len() || indices.iter().zip(&dims).any(|(k, n)| k >= n) {
            return None;
        }
        Some(XfInstance {
            transform: self.compose(indices),
            name: instance_name(indices),
        })
    }

    /// Iterates over all instances lazily, the last dimension varying fastest; yields exactly
    /// one instance (empty name) without arrays. Allocates nothing per step beyond the name.
    pub fn instance_iter(&self) -> InstanceIter<'_> {
        InstanceIter {
            spec: self,
            dims: self.dimensions(),
            next: Some(vec![0; self.dimensions().len()]),
        }
    }

    /// All instances, in [`instance_iter`](XfSpec::instance_iter) order.
    ///
    /// # Errors
    /// [`TransformError::TooManyInstances`] when [`instance_count`](XfSpec::instance_count)
    /// exceeds `max`; nothing is allocated then.
    pub fn try_instances(&self, max: usize) -> Result<Vec<XfInstance>, TransformError> {
        let count = self.instance_count();
        match usize::try_from(count) {
            Ok(n) if n <= max => Ok(self.instance_iter().collect()),
            _ => Err(TransformError::TooManyInstances { count, max }),
        }
    }

    /// All instances, at most [`DEFAULT_MAX_INSTANCES`] of them.
    ///
    /// # Truncation
    /// An array with more instances is silently truncated to the first
    /// [`DEFAULT_MAX_INSTANCES`]; use [`try_instances`](XfSpec::try_instances) to get an error
    /// instead, or [`instance_iter`](XfSpec::instance_iter) to stream.
    pub fn instances(&self) -> Vec<XfInstance> {
        self.instance_iter().take(DEFAULT_MAX_INSTANCES).collect()
    }

    /// Composes the groups for array indices `indices` (assumed to fit the dimensions).
    fn compose(&self, indices: &[u64]) -> Transform {
        let mut dim = 0;
        let mut total = Transform::IDENTITY;
        for g in &self.groups {
            let times = match g.repeat {
                Repeat::Times(n) => n,
                Repeat::Array(_) => {
                    let k = indices.get(dim).copied().unwrap_or(0);
                    dim += 1;
                    k
                }
            };
            total = total.then(&g.transform.repeated(times));
        }
        total
    }
}

/// Lazy iterator over the instances of an [`XfSpec`] (last dimension fastest).
#[derive(Clone, Debug)]
pub struct InstanceIter<'a> {
    /// The list being expanded.
    spec: &'a XfSpec,
    /// Its array counts.
    dims: Vec<u64>,
    /// Indices of the next instance; `None` when exhausted.
    next: Option<Vec<u64>>,
}

impl Iterator for InstanceIter<'_> {
    type Item = XfInstance;

    fn next(&mut self) -> Option<XfInstance> {
        let indices = self.next.take()?;
        let item = XfInstance {
            transform: self.spec.compose(&indices),
            name: instance_name(&indices),
        };
        // Advance like an odometer, last index fastest.
        let mut advanced = indices;
        let mut d = advanced.len();
        while d > 0 {
            d -= 1;
            advanced[d] += 1;
            if advanced[d] < self.dims[d] {
                self.next = Some(advanced);
                return Some(item);
            }
            advanced[d] = 0;
        }
        Some(item)
    }
}

/// `"a"` followed by the indices joined with `.`; empty without indices.
fn instance_name(indices: &[u64]) -> String {
    if indices.is_empty() {
        return String::new();
    }
    let joined: Vec<String> = indices.iter().map(u64::to_string).collect();
    format!("a{}", joined.join("."))
}

/// Accumulates the flags of one group, checking magnitudes after every flag.
struct GroupBuilder {
    repeat: Repeat,
    transform: Transform,
    /// The flag and count token that opened the group (for the leading group: its first
    /// flag and argument), for error messages about its repetition.
    origin: (&'static str, String),
}

impl GroupBuilder {
    fn new(repeat: Repeat, flag: &'static str, token: String) -> GroupBuilder {
        GroupBuilder {
            repeat,
            transform: Transform::IDENTITY,
            origin: (flag, token),
        }
    }

    /// Applies `t` after the group's flags so far; errors if the result leaves the range.
    fn apply(
        &mut self,
        flag: &'static str,
        token: &str,
        t: Transform,
    ) -> Result<(), TransformError> {
        if self.origin.0 == "xf" && !token.is_empty() {
            // The leading group is named after its first flag with an argument in messages.
            self.origin = (flag, token.to_string());
        }
        let next = self.transform.then(&t);
        if !within_limits(&next) {
            return Err(TransformError::OutOfRange {
                flag,
                token: token.to_string(),
            });
        }
        self.transform = next;
        Ok(())
    }

    fn finish(self) -> XfGroupWithOrigin {
        XfGroupWithOrigin {
            group: XfGroup {
                repeat: self.repeat,
                transform: self.transform,
            },
            origin: self.origin,
        }
    }
}

/// A group and the flag that opened it (dropped once the magnitudes are checked).
struct XfGroupWithOrigin {
    group: XfGroup,
    origin: (&'static str, String),
}

impl From<XfGroupWithOrigin> for XfGroup {
    fn from(g: XfGroupWithOrigin) -> XfGroup {
        g.group
    }
}

/// True when a transform's scale lies in [1/LIMIT, LIMIT] and its translation below LIMIT.
fn within_limits(t: &Transform) -> bool {
    t.is_finite()
        && (1.0 / MAGNITUDE_LIMIT..=MAGNITUDE_LIMIT).contains(&t.scale)
        && t.affine.translation.abs().max_element() <= MAGNITUDE_LIMIT
}

/// Checks that every instance, for every admissible repetition count, stays within
/// [`MAGNITUDE_LIMIT`], by bounding in logarithms: group j with scale sⱼ, translation τⱼ and
/// at most pⱼ repetitions contributes a factor ≤ max(1, sⱼ)^pⱼ (or ≥ min(1, sⱼ)^pⱼ) to the
/// scale and ≤ τⱼ·pⱼ·max(1, sⱼ)^pⱼ (times the later groups' scale) to the translation.
fn check_magnitudes(groups: &[XfGroupWithOrigin]) -> Result<(), TransformError> {
    let ln_limit = MAGNITUDE_LIMIT.ln();
    // Per group: (max repetitions p, ln of its scale). The builder keeps every scale within
    // [1/LIMIT, LIMIT], so the logarithm is finite.
    let terms: Vec<(f64, f64)> = groups
        .iter()
        .map(|g| {
            let p = match g.group.repeat {
                Repeat::Times(n) => n as f64,
                Repeat::Array(n) => n.saturating_sub(1) as f64,
            };
            (p, g.group.transform.scale.ln())
        })
        .collect();
    let out_of_range = |g: &XfGroupWithOrigin| TransformError::OutOfRange {
        flag: g.origin.0,
        token: g.origin.1.clone(),
    };
    // ln of the factor group j contributes to the scale at its largest / smallest (p = 0 → 1).
    let grow = |&(p, ln_s): &(f64, f64)| if p > 0.0 { p * ln_s.max(0.0) } else { 0.0 };
    let shrink = |&(p, ln_s): &(f64, f64)| if p > 0.0 { p * ln_s.min(0.0) } else { 0.0 };

    // Scale: each group alone, then all groups together (blamed on the largest contributor)
    for (g, t) in groups.iter().zip(&terms) {
        if !(grow(t) <= ln_limit && shrink(t) >= -ln_limit) {
            return Err(out_of_range(g));
        }
    }
    let ln_max_scale: f64 = terms.iter().map(grow).sum();
    let ln_min_scale: f64 = terms.iter().map(shrink).sum();
    let blame = |key: &dyn Fn(&(f64, f64)) -> f64| {
        groups
            .iter()
            .zip(&terms)
            .max_by(|a, b| key(a.1).total_cmp(&key(b.1)))
            .map(|(g, _)| out_of_range(g))
    };
    if ln_max_scale.is_nan() || ln_max_scale > ln_limit {
        return Err(blame(&grow).unwrap_or(TransformError::OutOfRange {
            flag: "-s",
            token: String::new(),
        }));
    }
    if ln_min_scale.is_nan() || ln_min_scale < -ln_limit {
        return Err(
            blame(&|t| -shrink(t)).unwrap_or(TransformError::OutOfRange {
                flag: "-s",
                token: String::new(),
            }),
        );
    }

    // Translation: |t_k| ≤ τ·k·max(1, s)^k per group, times the largest later scale
    let ln_groups = (groups.len().max(1) as f64).ln();
    for (g, t) in groups.iter().zip(&terms) {
        let tau = g.group.transform.affine.translation.length();
        let p = t.0;
        if tau > 0.0 && p > 0.0 {
            // Guard: tau > 0 and p > 0, so both logarithms are finite.
            let ln_translation = tau.ln() + p.ln() + grow(t) + ln_max_scale + ln_groups;
            if ln_translation.is_nan() || ln_translation > ln_limit {
                return Err(out_of_range(g));
            }
        }
    }
    Ok(())
}

/// Reads `N` finite numbers following the flag at `args[i]`.
fn numbers<const N: usize>(
    flag: &'static str,
    args: &[&str],
    i: usize,
) -> Result<[f64; N], TransformError> {
    let mut out = [0.0; N];
    for (j, slot) in out.iter_mut().enumerate() {
        let missing = |next: Option<String>| TransformError::MissingArgument {
            flag,
            expected: N,
            found: j,
            next,
        };
        let Some(&token) = args.get(i + 1 + j) else {
            return Err(missing(None));
        };
        match token.parse::<f64>() {
            Ok(v) if v.is_finite() => *slot = v,
            Ok(_) => {
                return Err(TransformError::NotFinite {
                    flag,
                    token: token.to_string(),
                });
            }
            Err(_) if looks_like_flag(token) => return Err(missing(Some(token.to_string()))),
            Err(_) => {
                return Err(TransformError::NotANumber {
                    flag,
                    token: token.to_string(),
                });
            }
        }
    }
    Ok(out)
}

/// Reads the non-negative integer count following the flag at `args[i]`.
fn count(flag: &'static str, args: &[&str], i: usize) -> Result<u64, TransformError> {
    let Some(&token) = args.get(i + 1) else {
        return Err(TransformError::MissingArgument {
            flag,
            expected: 1,
            found: 0,
            next: None,
        });
    };
    let owned = || token.to_string();
    if let Ok(n) = token.parse::<i128>() {
        return if n < 0 {
            Err(TransformError::NegativeCount {
                flag,
                token: owned(),
            })
        } else {
            u64::try_from(n).map_err(|_| TransformError::CountTooLarge {
                flag,
                token: owned(),
            })
        };
    }
    match token.parse::<f64>() {
        Ok(v) if !v.is_finite() => Err(TransformError::NotFinite {
            flag,
            token: owned(),
        }),
        // An integer too long for i128 (no '.', 'e' or sign issues): too large or negative.
        Ok(v)
            if token
                .bytes()
                .all(|b| b.is_ascii_digit() || b == b'+' || b == b'-') =>
        {
            if v < 0.0 {
                Err(TransformError::NegativeCount {
                    flag,
                    token: owned(),
                })
            } else {
                Err(TransformError::CountTooLarge {
                    flag,
                    token: owned(),
                })
            }
        }
        Ok(_) => Err(TransformError::NotAnInteger {
            flag,
            token: owned(),
        }),
        Err(_) if looks_like_flag(token) => Err(TransformError::MissingArgument {
            flag,
            expected: 1,
            found: 0,
            next: Some(owned()),
        }),
        Err(_) => Err(TransformError::NotANumber {
            flag,
            token: owned(),
        }),
    }
}

/// True for tokens such as `-t` or `-rx`: a minus sign followed by a letter (and not a
/// number such as `-inf`, which the caller has already tried to parse).
fn looks_like_flag(token: &str) -> bool {
    let mut chars = token.chars();
    chars.next() == Some('-') && chars.next().is_some_and(|c| c.is_ascii_alphabetic())
}

/// (sin, cos) of an angle in degrees, exact at multiples of 90°.
fn sin_cos_degrees(degrees: f64) -> (f64, f64) {
    let r = degrees.rem_euclid(360.0);
    if r == 0.0 {
        (0.0, 1.0)
    } else if r == 90.0 {
        (1.0, 0.0)
    } else if r == 180.0 {
        (0.0, -1.0)
    } else if r == 270.0 {
        (-1.0, 0.0)
    } else {
        r.to_radians().sin_cos()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    fn spec(list: &str) -> XfSpec {
        let args: Vec<&str> = list.split_whitespace().collect();
        parse_xf(&args).unwrap_or_else(|e| panic!("{list}: {e}"))
    }

    fn err(list: &str) -> TransformError {
        let args: Vec<&str> = list.split_whitespace().collect();
        parse_xf(&args).expect_err(list)
    }

    fn near(a: DVec3, b: DVec3, tol: f64) -> bool {
        (a - b).abs().max_element() <= tol
    }

    #[test]
    fn empty_list_is_the_identity() {
        let s = spec("");
        assert_eq!(s.transform(), Transform::identity());
        assert_eq!(s.instance_count(), 1);
        let inst = s.instances();
        assert_eq!(inst.len(), 1);
        assert_eq!(inst[0].name, "");
        assert!(!s.is_array());
    }

    #[test]
    fn rz_90_maps_x_to_y_exactly() {
        let t = spec("-rz 90").transform();
        assert_eq!(t.point(DVec3::X), DVec3::Y);
        assert_eq!(t.direction(DVec3::X), DVec3::Y);
        assert!(!t.reverses());
        // Right-hand rule about x and y too.
        assert_eq!(spec("-rx 90").transform().point(DVec3::Y), DVec3::Z);
        assert_eq!(spec("-ry 90").transform().point(DVec3::Z), DVec3::X);
        let t = spec("-rz 30").transform();
        let (s, c) = 30f64.to_radians().sin_cos();
        assert!(near(t.point(DVec3::X), DVec3::new(c, s, 0.0), 1e-15));
    }

    #[test]
    fn flags_act_in_written_order() {
        let a = spec("-t 1 0 0 -rz 90").transform();
        assert_eq!(a.point(DVec3::ZERO), DVec3::Y);
        let b = spec("-rz 90 -t 1 0 0").transform();
        assert_eq!(b.point(DVec3::ZERO), DVec3::X);
    }

    #[test]
    fn rotation_about_an_offset_vertical_axis() {
        let t = spec("-t -15 0 35 -ry -20 -t 15 0 -35").transform();
        // Points on the axis x = 15, z = -35 stay put.
        for y in [-3.0, 0.0, 7.5] {
            let p = DVec3::new(15.0, y, -35.0);
            assert!(near(t.point(p), p, 1e-12), "{}", t.point(p));
        }
        // A point 1 m off the axis turns by -20° about +y.
        let (s, c) = (-20f64).to_radians().sin_cos();
        let q = t.point(DVec3::new(16.0, 2.0, -35.0));
        assert!(near(q, DVec3::new(15.0 + c, 2.0, -35.0 - s), 1e-12), "{q}");
        assert!(near(
            q - DVec3::new(15.0, 2.0, -35.0),
            DVec3::new(c, 0.0, -s),
            1e-12
        ));
    }

    #[test]
    fn nested_xf_applies_inner_first() {
        // DOC: `xf -t 5 0 0` then inner `xf -rx 180`: a ring at (0,10,0) facing +z ends up at
        // (5,-10,0) facing -z.
        let outer = spec("-t 5 0 0").transform();
        let inner = spec("-rx 180").transform();
        let total = inner.then(&outer);
        assert_eq!(
            total.point(DVec3::new(0.0, 10.0, 0.0)),
            DVec3::new(5.0, -10.0, 0.0)
        );
        assert_eq!(total.direction(DVec3::Z), -DVec3::Z);
        // Same as the prepended list.
        assert_eq!(total, spec("-rx 180 -t 5 0 0").transform());
    }

    #[test]
    fn mirrors_reverse_handedness() {
        let t = spec("-mx").transform();
        assert!(t.reverses());
        assert_eq!(
            t.point(DVec3::new(1.0, 2.0, 3.0)),
            DVec3::new(-1.0, 2.0, 3.0)
        );
        assert_eq!(t.direction(DVec3::X), -DVec3::X);
        assert_eq!(t.scale(), 1.0);
        assert!(!spec("-mx -my").transform().reverses());
        assert!(spec("-mx -my -mz").transform().reverses());
        let neg = spec("-s -2").transform();
        assert!(neg.reverses());
        assert_eq!(neg.scale(), 2.0);
        assert_eq!(neg.point(DVec3::ONE), DVec3::splat(-2.0));
        assert_eq!(neg.direction(DVec3::Y), -DVec3::Y);
        assert!(!spec("-s -2 -mz").transform().reverses());
        // -i repeats a mirror: even repetitions cancel.
        assert!(!spec("-i 2 -my").transform().reverses());
        assert!(spec("-i 3 -my").transform().reverses());
    }

    #[test]
    fn scale_multiplies_lengths() {
        let t = spec("-s .0254").transform();
        assert_eq!(t.scale(), 0.0254);
        assert_eq!(t.length(10.0), 0.254);
        assert_eq!(t.length(-1.0), -0.0254);
        assert_eq!(t.point(DVec3::X), DVec3::new(0.0254, 0.0, 0.0));
        assert_eq!(t.direction(DVec3::X), DVec3::X);
        let t = spec("-s 2 -rz 90 -s 3 -t 1 1 1").transform();
        assert_eq!(t.scale(), 6.0);
        assert!(near(t.direction(DVec3::X), DVec3::Y, 1e-15));
    }

    #[test]
    fn iteration_repeats_the_following_group() {
        assert_eq!(
            spec("-i 3 -t 1 0 0").transform().point(DVec3::ZERO),
            DVec3::new(3.0, 0.0, 0.0)
        );
        assert_eq!(spec("-i 0 -t 1 0 0").transform(), Transform::identity());
        // Leading flags once, then the group 2 times, then the next group once.
        let t = spec("-t 0 0 1 -i 2 -rz 90 -i 1 -t 5 0 0").transform();
        assert_eq!(t.point(DVec3::X), DVec3::new(4.0, 0.0, 1.0));
        // Huge repetition counts of a pure rotation are cheap and exact (360° periods).
        let t = spec("-i 1000000000000 -rz 90").transform();
        assert_eq!(t.point(DVec3::X), DVec3::X);
    }

    #[test]
    fn zero_scale_stops_parsing() {
        let s = spec("-t 1 0 0 -s 0 -t 5 0 0 junk");
        assert_eq!(s.stopped_at(), Some(4));
        assert_eq!(s.transform().point(DVec3::ZERO), DVec3::X);
        let s = spec("-s 0");
        assert_eq!(s.stopped_at(), Some(0));
        assert_eq!(s.transform(), Transform::identity());
        assert_eq!(spec("-s 1").stopped_at(), None);
    }

    #[test]
    fn doc_three_dimensional_array() {
        let s = spec("-a 3 -t 1 0 0 -a 4 -t 0 1 0 -a 5 -t 0 0 1 -i 1 -t 15 30 45");
        assert_eq!(s.dimensions(), vec![3, 4, 5]);
        assert_eq!(s.instance_count(), 60);
        let inst = s.instances();
        assert_eq!(inst.len(), 60);
        let mut n = 0;
        for i in 0..3 {
            for j in 0..4 {
                for k in 0..5 {
                    let p = inst[n].transform.point(DVec3::ZERO);
                    let expected = DVec3::new(15.0 + i as f64, 30.0 + j as f64, 45.0 + k as f64);
                    assert_eq!(p, expected, "instance {n}");
                    assert_eq!(inst[n].name, format!("a{i}.{j}.{k}"));
                    n += 1;
                }
            }
        }
        assert_eq!(s.instance(&[2, 3, 4]), Some(inst[59].clone()));
        assert_eq!(s.instance(&[3, 0, 0]), None);
        assert_eq!(s.instance(&[0, 0]), None);
    }

    #[test]
    fn blinds_array_has_33_slats() {
        let s = spec("-rx -20 -a 33 -t 0 .03 0");
        let inst = s.try_instances(1000).unwrap();
        assert_eq!(inst.len(), 33);
        assert_eq!(inst[0].name, "a0");
        assert_eq!(inst[32].name, "a32");
        let (sn, c) = (-20f64).to_radians().sin_cos();
        for (k, slat) in inst.iter().enumerate() {
            let p = slat.transform.point(DVec3::Z);
            let expected = DVec3::new(0.0, -sn + 0.03 * k as f64, c);
            assert!(near(p, expected, 1e-12), "{k}: {p}");
        }
    }

    #[test]
    fn groups_between_arrays_compose_in_order() {
        let s = spec("-a 2 -t 1 0 0 -i 2 -t 0 0 1");
        let inst = s.instances();
        assert_eq!(inst.len(), 2);
        assert_eq!(
            inst[1].transform.point(DVec3::ZERO),
            DVec3::new(1.0, 0.0, 2.0)
        );
        assert_eq!(s.groups().len(), 3);
        assert_eq!(s.groups()[1].repeat, Repeat::Array(2));
        assert_eq!(s.groups()[2].repeat, Repeat::Times(2));
    }

    #[test]
    fn huge_arrays_are_refused_before_expanding() {
        let s = spec("-a 100000 -t 1 0 0 -a 100000 -t 0 1 0");
        assert_eq!(s.instance_count(), 10_000_000_000);
        let e = s.try_instances(1_000_000).unwrap_err();
        assert_eq!(
            e.to_string(),
            "xf -a: the array has 10000000000 instances, more than the limit of 1000000"
        );
        let first: Vec<XfInstance> = s.instance_iter().take(3).collect();
        assert_eq!(first[2].name, "a0.2");
        let s = spec(&"-a 4294967296 ".repeat(3));
        assert_eq!(s.instance_count(), u64::MAX);
    }

    #[test]
    fn errors_name_the_flag_and_token() {
        // (list, the flag the message must name, the offending token it must quote)
        let cases = [
            ("-q 1", "", "'-q'"),
            ("-t 1 2", "-t", "found 2"),
            ("-t 1 2 -rx 5", "-t", "'-rx'"),
            ("-rx abc", "-rx", "'abc'"),
            ("-s nan", "-s", "'nan'"),
            ("-t 1 inf 0", "-t", "'inf'"),
            ("-ry 1e999", "-ry", "'1e999'"),
            ("-i -2 -t 1 0 0", "-i", "'-2'"),
            ("-a 2.5 -t 1 0 0", "-a", "'2.5'"),
            ("-a 0", "-a", "'0'"),
            ("-i", "-i", "found 0"),
            ("-a -rx 3", "-a", "'-rx'"),
            (
                "-i 99999999999999999999999",
                "-i",
                "'99999999999999999999999'",
            ),
            ("-sx 2", "-sx", " 2:"),
            ("-sz 1", "-sz", " 1:"),
            ("-s 1e200 -s 1e200", "-s", "1e200"),
            ("-i 100000 -s 2", "-i", "100000"),
            ("-a 1000 -s 1e-1", "-a", "1000"),
            ("-a 2 -t 1e300 0 0 -s 1e300", "-s", "1e300"),
            ("-t 1e300 0 0 -a 3 -s 1e200", "-a", "3"),
            ("5", "", "'5'"),
        ];
        for (list, flag, needle) in cases {
            let msg = err(list).to_string();
            assert!(
                msg.starts_with(format!("xf {flag}").trim_end()),
                "{list}: {msg}"
            );
            assert!(msg.contains(needle), "{list}: {msg} lacks {needle}");
        }
        assert!(matches!(
            err("-sy 2"),
            TransformError::NonUniformScale { flag: "-sy", .. }
        ));
        assert!(matches!(
            err("-t 1 2"),
            TransformError::MissingArgument { found: 2, .. }
        ));
        assert!(matches!(err("-a 2.5"), TransformError::NotAnInteger { .. }));
        assert!(matches!(err("-i -2"), TransformError::NegativeCount { .. }));
        assert!(matches!(
            err("-t 1 NaN 0"),
            TransformError::NotFinite { .. }
        ));
        let nine = "-a 2 ".repeat(9);
        let e = err(&nine);
        assert!(matches!(e, TransformError::TooManyDimensions { .. }));
        assert!(e.to_string().contains("-a 2"), "{e}");
        assert!(parse_xf(&"-a 2 ".repeat(8).split_whitespace().collect::<Vec<_>>()).is_ok());
    }

    #[test]
    fn repeated_matches_naive_repetition() {
        let g = spec("-rz 17 -t 0.5 0 0.25 -s 1.01").transform();
        let mut naive = Transform::identity();
        for n in 0..20u64 {
            let fast = g.repeated(n);
            let (fm, nm) = (fast.affine().matrix3, naive.affine().matrix3);
            assert!(fm.abs_diff_eq(nm, 1e-12), "{n}: {fm} vs {nm}");
            assert!(near(
                fast.affine().translation,
                naive.affine().translation,
                1e-12
            ));
            assert!((fast.scale() - naive.scale()).abs() < 1e-12);
            naive = naive.then(&g);
        }
    }

    /// One random flag of a valid list, as tokens.
    fn flag() -> impl Strategy<Value = Vec<String>> {
        let num = |lo: f64, hi: f64| (lo..hi).prop_map(|v| format!("{v}"));
        prop_oneof![
            (num(-100.0, 100.0), num(-100.0, 100.0), num(-100.0, 100.0))
                .prop_map(|(a, b, c)| vec!["-t".into(), a, b, c]),
            (
                prop_oneof![Just("-rx"), Just("-ry"), Just("-rz")],
                num(-720.0, 720.0)
            )
                .prop_map(|(f, a)| vec![f.to_string(), a]),
            (0.05..20.0f64, any::<bool>())
                .prop_map(|(s, neg)| vec!["-s".into(), format!("{}", if neg { -s } else { s })]),
            prop_oneof![Just("-mx"), Just("-my"), Just("-mz")].prop_map(|f| vec![f.to_string()]),
            (0u64..4).prop_map(|n| vec!["-i".into(), n.to_string()]),
            (1u64..4).prop_map(|n| vec!["-a".into(), n.to_string()]),
        ]
    }

    proptest! {
        #[test]
        fn directions_stay_unit_and_points_finite(
            flags in proptest::collection::vec(flag(), 0..10),
            dir in (-1.0..1.0f64, -1.0..1.0f64, -1.0..1.0f64),
            p in (-1e3..1e3f64, -1e3..1e3f64, -1e3..1e3f64),
        ) {
            let tokens: Vec<String> = flags.into_iter().flatten().collect();
            let args: Vec<&str> = tokens.iter().map(String::as_str).collect();
            let d = DVec3::new(dir.0, dir.1, dir.2);
            prop_assume!(d.length() > 1e-3);
            let d = d.normalize();
            let p = DVec3::new(p.0, p.1, p.2);
            match parse_xf(&args) {
                Ok(spec) => {
                    prop_assert!(spec.instance_count() <= 4u64.pow(8));
                    for inst in spec.instance_iter().take(512) {
                        let t = inst.transform;
                        prop_assert!(t.is_finite());
                        prop_assert!(t.scale() > 0.0);
                        prop_assert!((t.direction(d).length() - 1.0).abs() < 1e-9);
                        prop_assert!(t.point(p).is_finite());
                        let det = t.affine().matrix3.determinant();
                        prop_assert_eq!(det < 0.0, t.reverses());
                    }
                }
                // Only an excess of array dimensions or of magnitude can fail here.
                Err(e) => prop_assert!(matches!(
                    e,
                    TransformError::TooManyDimensions { .. } | TransformError::OutOfRange { .. }
                ), "{}", e),
            }
        }

        #[test]
        fn arbitrary_tokens_never_panic(
            tokens in proptest::collection::vec(
                prop_oneof![
                    Just("-t".to_string()), Just("-rx".to_string()), Just("-s".to_string()),
                    Just("-i".to_string()), Just("-a".to_string()), Just("-mx".to_string()),
                    Just("-sx".to_string()), "[-+.0-9eE]{1,6}", "[a-z]{1,3}",
                ],
                0..16,
            ),
        ) {
            let args: Vec<&str> = tokens.iter().map(String::as_str).collect();
            if let Ok(spec) = parse_xf(&args)
                && let Ok(inst) = spec.try_instances(10_000)
            {
                for i in inst {
                    prop_assert!(i.transform.is_finite());
                }
            }
        }
    }
}
