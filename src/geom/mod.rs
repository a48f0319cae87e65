//! Pure geometry: rays, frames, sampling warps, the counter-based RNG and the BVH.
//! No I/O, no async, no logging.

pub mod bvh;
pub mod frame;
pub mod intersect;
pub mod lds;
pub mod ray;
pub mod rng;
pub mod sampling;

#[cfg(test)]
mod chi2;
