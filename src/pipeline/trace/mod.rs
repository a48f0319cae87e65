//! Particle tracing (paper §2.1, §3.1; PAPER-NOTES.md formula 1): photons from every light,
//! scattered by the materials, their hits on diffuse and glossy surfaces stored compactly.
//!
//! Work is cut into *units* of [`TraceParams::unit_photons`] consecutive photons of one
//! light; photon k of light i always draws from `Rng::new(seed, i, k)`, so a unit's hits do
//! not depend on the thread count or on when it is traced. Units are traced in parallel in
//! *waves*; a wave's hits are grouped by surface (stable, so in photon order) and handed to
//! the sink, which appends them to the surfaces' hit files. The caller commits the batch
//! (the new emitted counts m_i) once the sink has everything.

pub mod emit;
pub mod hit;
pub mod transport;

use rayon::prelude::*;

pub use transport::{
    CANCEL_CHECK_PHOTONS, SurfaceRecord, TraceContext, TraceStats, trace_photon,
    trace_photon_in_run,
};

use hit::HIT_BYTES;

use crate::cancel::Cancelled;
use crate::pipeline::params::TraceParams;
use crate::scene::Scene;

/// How many photons a batch adds.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "snake_case", tag = "for")]
pub enum Budget {
    /// `count` photons in all, shared among the lights in proportion to their power.
    All {
        /// Photons to add.
        count: u64,
    },
    /// `count` photons for light `light` alone. The paper notes that raising one light
    /// alone biases the solution; the caller reports it.
    Light {
        /// Light index.
        light: u32,
        /// Photons to add.
        count: u64,
    },
}

/// Part of every budget shared evenly among the lights with power, whatever their power:
/// with shares by power alone, a 1e-6 W light beside a 1e6 W one gets no photon of any
/// practical budget and its surfaces stay black. Per-light scaling (Phi_i / m_i) keeps the
/// solution exact for any split; the even part only costs a little variance where powers
/// differ.
pub const EVEN_SHARE: f64 = 0.05;

/// Share of each light in the photon budget: `(1 - EVEN_SHARE)` by its mean power over the
/// RGB channels, plus `EVEN_SHARE` split evenly among the lights with power (lights without
/// power get none).
pub fn power_shares(scene: &Scene) -> Vec<f64> {
    let p: Vec<f64> = (0..scene.lights.len())
        .map(|i| scene.light_power(i).element_sum().max(0.0) / 3.0)
        .collect();
    let total: f64 = p.iter().sum();
    let powered = p.iter().filter(|&&x| x > 0.0).count();
    // Guard: a scene without power emits nothing (every share 0), so `powered >= 1` below.
    if total > 0.0 && total.is_finite() {
        let even = EVEN_SHARE / powered as f64;
        p.iter()
            .map(|&x| {
                if x > 0.0 {
                    (1.0 - EVEN_SHARE) * x / total + even
                } else {
                    0.0
                }
            })
            .collect()
    } else {
        vec![0.0; p.len()]
    }
}

/// Photons each light should have emitted after `total` photons in all: `total * share`,
/// rounded by largest remainder so that the counts sum to `total`. Depends on `total` only,
/// so that several batches reach the same counts as one batch of their sum.
pub fn target_counts(shares: &[f64], total: u64) -> Vec<u64> {
    let exact: Vec<f64> = shares.iter().map(|s| s * total as f64).collect();
    let mut counts: Vec<u64> = exact.iter().map(|x| x.floor() as u64).collect();
    let assigned: u64 = counts.iter().sum();
    let mut order: Vec<usize> = (0..shares.len()).filter(|&i| shares[i] > 0.0).collect();
    order.sort_by(|&a, &b| {
        let fa = exact[a] - exact[a].floor();
        let fb = exact[b] - exact[b].floor();
        fb.total_cmp(&fa).then(a.cmp(&b))
    });
    // Shares sum to 1, so fewer than `order.len()` photons are missing (a few more only
    // through rounding of the shares themselves: cycle then).
    let missing = total.saturating_sub(assigned) as usize;
    if !order.is_empty() {
        for &i in order.iter().cycle().take(missing) {
            counts[i] += 1;
        }
    }
    counts
}

/// Photons per light that batch `budget` adds, given the counts emitted so far.
pub fn allocate(scene: &Scene, emitted: &[u64], budget: Budget) -> Vec<u64> {
    let mut add = vec![0; scene.lights.len()];
    match budget {
        Budget::All { count } => {
            let done: u64 = emitted.iter().sum();
            let target = target_counts(&power_shares(scene), done + count);
            for i in 0..add.len() {
                add[i] = target[i].saturating_sub(emitted[i]);
            }
        }
        Budget::Light { light, count } => {
            if let Some(a) = add.get_mut(light as usize) {
                *a = count;
            }
        }
    }
    add
}

/// One unit of parallel work: photons `start..end` of `light`.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct WorkUnit {
    /// Light index.
    pub light: u32,
    /// First photon index.
    pub start: u64,
    /// One past the last photon index.
    pub end: u64,
}

/// Cuts the batch (photons `emitted[i]..emitted[i] + add[i]` of each light i) into units.
pub fn work_units(emitted: &[u64], add: &[u64], params: &TraceParams) -> Vec<WorkUnit> {
    let mut units = Vec::new();
    for (i, (&from, &n)) in emitted.iter().zip(add).enumerate() {
        let mut s = from;
        while s < from + n {
            let e = (s + params.unit_photons).min(from + n);
            units.push(WorkUnit {
                light: i as u32,
                start: s,
                end: e,
            });
            s = e;
        }
    }
    units
}

/// Traces one unit, appending its records to `out`. Stops early, with part of the unit's
/// records, once the context's token is cancelled (checked every
/// [`CANCEL_CHECK_PHOTONS`] photons): [`run_batch`] then hands none of them on.
pub fn trace_unit(ctx: &TraceContext, unit: WorkUnit, out: &mut Vec<SurfaceRecord>) -> TraceStats {
    let mut stats = TraceStats::default();
    let mut halton = ctx.halton_run(unit.light);
    let mut k = unit.start;
    while k < unit.end {
        if ctx.cancel.is_cancelled() {
            break;
        }
        let end = unit.end.min(k.saturating_add(CANCEL_CHECK_PHOTONS));
        for k in k..end {
            trace_photon_in_run(ctx, unit.light, k, &mut halton, out, &mut stats);
        }
        k = end;
    }
    stats
}

/// Receives a wave's records of one surface: `(surface, records)`.
pub type Sink<'a, E> = dyn FnMut(u32, &[u8]) -> Result<(), E> + 'a;

/// Traces a batch: every unit, in waves, handing each wave's records to `sink` grouped by
/// surface (`sink(surface, records)`, records concatenated, photon order kept). `progress`
/// is told the photons done so far and the total after every wave.
///
/// A cancelled context's token ([`TraceContext::cancel`]) stops the batch within
/// [`CANCEL_CHECK_PHOTONS`] photons per unit in flight; no wave traced after the
/// cancellation reaches the sink.
///
/// # Errors
/// The first error the sink returns, or [`Cancelled`] (as `E`); the batch is then
/// incomplete and must not be committed.
pub fn run_batch<E: From<Cancelled>>(
    ctx: &TraceContext,
    units: &[WorkUnit],
    sink: &mut Sink<'_, E>,
    progress: &mut dyn FnMut(u64, u64),
) -> Result<TraceStats, E> {
    let total: u64 = units.iter().map(|u| u.end - u.start).sum();
    let waves: Vec<&[WorkUnit]> = units.chunks(ctx.params.wave_units.max(1)).collect();
    let mut done = 0;
    let mut stats = TraceStats::default();
    let mut bytes = Vec::new();
    // Two sets of per-unit buffers: the pool traces wave i + 1 into one while this thread
    // hands wave i to the sink from the other, so that the (serial) grouping and writing
    // does not leave a core idle. Buffers are reused, so that pages are not faulted in
    // again for every wave.
    let mut spare: Vec<UnitBuffer> = Vec::new();
    let mut ready = waves.first().map(|w| trace_wave(ctx, w, Vec::new()));
    for i in 0..waves.len() {
        let Some(current) = ready.take() else { break };
        // Sticky: a unit that stopped early set the flag before it stopped, so a wave cut
        // short is never written.
        ctx.cancel.check()?;
        let next = waves.get(i + 1).copied();
        let buffers = std::mem::take(&mut spare);
        let mut traced = None;
        // In the caller's rayon pool (its size is the caller's choice): the spawned wave runs
        // on the pool while this thread writes, and this thread helps once it is done.
        let written = rayon::in_place_scope(|scope| {
            if let Some(w) = next {
                let slot = &mut traced;
                scope.spawn(move |_| *slot = Some(trace_wave(ctx, w, buffers)));
            }
            write_wave(&current.records, sink, &mut bytes)
        });
        // On a sink error the wave traced meanwhile is dropped: the batch is incomplete.
        written?;
        stats.add(&current.stats);
        done += waves[i].iter().map(|u| u.end - u.start).sum::<u64>();
        progress(done, total);
        spare = current.records;
        ready = traced;
    }
    Ok(stats)
}

/// One traced wave: per unit its records, sorted by surface (stable: photon order kept
/// within a surface), and the wave's counts.
struct WaveOutput {
    records: Vec<UnitBuffer>,
    stats: TraceStats,
}

/// A unit's records grouped by surface for the sink (reused from wave to wave, so its
/// pages are faulted in once).
#[derive(Default)]
struct UnitBuffer {
    /// The records' bytes grouped by surface, ascending, photon order kept within a
    /// surface (filled by [`UnitBuffer::group_by_surface`]).
    grouped: Vec<[u8; HIT_BYTES]>,
    /// Per surface that has records, ascending: `(surface, end of its run in grouped)`.
    runs: Vec<(u32, u32)>,
    /// Per surface: its count, then its next slot (the counting sort's table).
    counts: Vec<u32>,
}

impl UnitBuffer {
    /// Groups the records by surface, stably (photon order kept within a surface), into
    /// `grouped` and `runs`: a counting sort over `surfaces` keys, O(records + surfaces),
    /// where the comparison sort was 4% of a trace's instructions, and the grouped bytes
    /// contiguous, so that the writer copies a run at a time instead of a record at a
    /// time. Where the surfaces outnumber the records many times (a unit's photons meet
    /// few of a large scene's surfaces), the comparison sort is cheaper and groups the same.
    fn group_by_surface(&mut self, records: &mut [SurfaceRecord], surfaces: usize) {
        let n = records.len();
        self.grouped.clear();
        self.runs.clear();
        if surfaces > 4 * n.max(64) || records.iter().any(|r| r.0 as usize >= surfaces) {
            records.sort_by_key(|r| r.0);
            self.grouped.extend(records.iter().map(|r| r.1));
            let mut end = 0u32;
            for run in records.chunk_by(|a, b| a.0 == b.0) {
                end += run.len() as u32;
                self.runs.push((run[0].0, end));
            }
            return;
        }
        self.counts.clear();
        self.counts.resize(surfaces, 0);
        for r in records.iter() {
            self.counts[r.0 as usize] += 1;
        }
        let mut first = 0u32;
        for (surface, c) in self.counts.iter_mut().enumerate() {
            let k = *c;
            *c = first;
            first += k;
            if k > 0 {
                self.runs.push((surface as u32, first));
            }
        }
        self.grouped.resize(n, [0; HIT_BYTES]);
        for r in records.iter() {
            let slot = &mut self.counts[r.0 as usize];
            self.grouped[*slot as usize] = r.1;
            *slot += 1;
        }
    }
}

/// Traces the units of one wave in parallel into `buffers` (reused; one per unit) and
/// sorts each unit's records by surface in the same parallel task.
fn trace_wave(ctx: &TraceContext, wave: &[WorkUnit], mut buffers: Vec<UnitBuffer>) -> WaveOutput {
    buffers.resize_with(wave.len(), UnitBuffer::default);
    let surfaces = ctx.scene.surfaces.len();
    // A unit's records go to a scratch buffer that its worker reuses for every unit, so
    // that it stays in the core's cache: written to a buffer of its own, each unit's
    // records missed the cache on every store (the wave's buffers are several MB), and
    // those stores were a fifth of the tracing loop's own time.
    let per_unit: Vec<TraceStats> = wave
        .par_iter()
        .zip(buffers.par_iter_mut())
        .map_init(Vec::new, |scratch, (u, out)| {
            scratch.clear();
            let stats = trace_unit(ctx, *u, scratch);
            out.group_by_surface(scratch, surfaces);
            stats
        })
        .collect();
    let mut stats = TraceStats::default();
    for s in &per_unit {
        stats.add(s);
    }
    WaveOutput {
        records: buffers,
        stats,
    }
}

/// Hands a wave's records to the sink surface by surface, ascending; within a surface unit
/// by unit, in order. That is the stable sort by surface of all units' records in unit
/// order (the hit files do not depend on how the work was cut among threads), made as a
/// merge of the units' runs.
fn write_wave<E>(
    units: &[UnitBuffer],
    sink: &mut Sink<'_, E>,
    bytes: &mut Vec<u8>,
) -> Result<(), E> {
    // Per unit: the next run, and where it starts in `grouped`.
    let mut cursor = vec![(0usize, 0u32); units.len()];
    loop {
        let next = units
            .iter()
            .zip(&cursor)
            .filter_map(|(u, &(run, _))| u.runs.get(run).map(|r| r.0))
            .min();
        let Some(surface) = next else {
            return Ok(());
        };
        bytes.clear();
        for (u, (run, start)) in units.iter().zip(cursor.iter_mut()) {
            if let Some(&(s, end)) = u.runs.get(*run)
                && s == surface
            {
                bytes.extend_from_slice(u.grouped[*start as usize..end as usize].as_flattened());
                *run += 1;
                *start = end;
            }
        }
        sink(surface, bytes)?;
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn cumulative_targets_do_not_depend_on_how_the_total_was_split() {
        let shares = [0.5, 0.3, 0.2 - 1e-9, 1e-9, 0.0];
        for total in [0, 1, 2, 3, 7, 1000, 12345] {
            let t = target_counts(&shares, total);
            assert_eq!(t.iter().sum::<u64>(), total, "{t:?}");
            assert_eq!(t[4], 0);
        }
        // Uniform shares split evenly.
        assert_eq!(target_counts(&[0.25; 4], 10), vec![3, 3, 2, 2]);
    }

    /// Random records of `n` units over `surfaces` surfaces, in photon order.
    fn random_units(seed: u64, n: usize, surfaces: u32) -> Vec<Vec<SurfaceRecord>> {
        let mut rng = crate::geom::rng::Rng::new(seed, 0, 0);
        (0..n)
            .map(|u| {
                (0..(u * 13) % 40)
                    .map(|i| {
                        let key = (rng.next_f64() * surfaces as f64) as u32;
                        (
                            key,
                            [
                                (u * 40 + i) as u8,
                                u as u8,
                                i as u8,
                                0,
                                0,
                                0,
                                0,
                                0,
                                0,
                                0,
                                0,
                                0,
                                0,
                                0,
                                0,
                                1,
                            ],
                        )
                    })
                    .collect()
            })
            .collect()
    }

    /// The merge of the units' runs hands the sink exactly what the stable sort by surface
    /// of all records in unit order gives, and a sink error stops it.
    #[test]
    fn a_wave_is_written_as_its_stable_sort_by_surface() {
        let units = random_units(3, 7, 9);
        let buffers: Vec<UnitBuffer> = units
            .iter()
            .map(|records| {
                let mut b = UnitBuffer::default();
                b.group_by_surface(&mut records.clone(), 9);
                b
            })
            .collect();
        let mut want: Vec<SurfaceRecord> = units.concat();
        want.sort_by_key(|r| r.0);
        let mut got: Vec<(u32, Vec<u8>)> = Vec::new();
        let mut bytes = Vec::new();
        write_wave::<()>(
            &buffers,
            &mut |s, b| {
                got.push((s, b.to_vec()));
                Ok(())
            },
            &mut bytes,
        )
        .unwrap();
        let mut expect: Vec<(u32, Vec<u8>)> = Vec::new();
        for run in want.chunk_by(|a, b| a.0 == b.0) {
            expect.push((run[0].0, run.iter().flat_map(|r| r.1).collect()));
        }
        assert_eq!(got, expect);
        let mut calls = 0;
        let r = write_wave(
            &buffers,
            &mut |_, _| {
                calls += 1;
                Err("disk full")
            },
            &mut bytes,
        );
        assert_eq!((r, calls), (Err("disk full"), 1));
    }

    /// The grouping is the stable sort by surface, on both of its paths (few surfaces;
    /// surfaces outnumbering the records, and a key beyond the count), buffers reused.
    #[test]
    fn the_grouping_by_surface_is_the_stable_sort() {
        let mut buffer = UnitBuffer::default();
        for (seed, surfaces) in [(1, 3), (2, 1), (3, 7), (4, 5000), (5, 9)] {
            for (round, mut records) in random_units(seed, 12, surfaces).into_iter().enumerate() {
                if surfaces == 9 && round == 11 {
                    records[3].0 = 11;
                }
                let mut want = records.clone();
                want.sort_by_key(|r| r.0);
                buffer.group_by_surface(&mut records, surfaces as usize);
                let mut got = Vec::new();
                let mut start = 0;
                for &(s, end) in &buffer.runs {
                    assert!(end > start, "empty run");
                    for r in &buffer.grouped[start as usize..end as usize] {
                        got.push((s, *r));
                    }
                    start = end;
                }
                assert_eq!(start as usize, buffer.grouped.len());
                assert_eq!(got, want, "seed {seed}, round {round}");
            }
        }
    }

    #[test]
    fn units_cover_the_batch_exactly() {
        let p = TraceParams {
            unit_photons: 10,
            ..TraceParams::default()
        };
        let u = work_units(&[5, 0], &[25, 3], &p);
        assert_eq!(u.len(), 4);
        assert_eq!(
            u[0],
            WorkUnit {
                light: 0,
                start: 5,
                end: 15
            }
        );
        assert_eq!(
            u[2],
            WorkUnit {
                light: 0,
                start: 25,
                end: 30
            }
        );
        assert_eq!(
            u[3],
            WorkUnit {
                light: 1,
                start: 0,
                end: 3
            }
        );
    }
}
