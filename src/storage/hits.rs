//! Hit files: one append-only file per surface (the paper's sort/merge output), plus a
//! manifest that is the single source of truth for what is committed.
//!
//! A trace *batch* appends records past each file's committed end, then [`HitStore::commit`]
//! syncs the files and replaces the manifest atomically with the new counts, checksums and
//! emitted photon counts. A batch interrupted before that (a crash, an error, a dropped
//! [`HitStore`] without commit) leaves only uncommitted tails, which [`HitStore::open`]
//! truncates: a batch is counted completely or not at all.
//!
//! File layout (`s0000042.hits`), little-endian: a 72-byte header (magic `PSHITS01`,
//! format version u32, surface u32, record size u32, reserved u32, committed record count
//! u64, checksum of the committed records u64, four f64 of caller metadata, e.g. the chart
//! bounds the records were quantised against), then the records.
//!
//! Versions: 4 (written by new stores) is 3 whose records carry the tracer's direct-light
//! flag ([`DIRECT_FLAG_VERSION`]); 3 checksums with [`record_words_checksum`]; 2 with the
//! byte-wise [`fnv1a`]. An older store is read, appended to and committed as its own version
//! (its checksums stay comparable, and its older records have no flag).

use std::collections::HashMap;
use std::fs::{self, File, OpenOptions};
use std::io::{Read, Seek, SeekFrom, Write};
use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};

use super::StorageError;
use super::atomic::write_atomic;
use super::error::io_error as io_err;

/// Magic bytes at the start of every hit file.
pub const MAGIC: &[u8; 8] = b"PSHITS01";
/// Version of the hit file and manifest format written by new stores.
pub const FORMAT_VERSION: u32 = 4;
/// The first version whose every record says whether it is direct light: an older store
/// serves the pure density estimate only.
pub const DIRECT_FLAG_VERSION: u32 = 4;
/// The oldest version still opened (see the module documentation).
pub const OLDEST_VERSION: u32 = 2;
/// Header size, bytes.
pub const HEADER_BYTES: usize = 72;
/// Most files kept open while a batch appends (the rest are closed, and synced at commit).
const MAX_OPEN: usize = 256;
/// More files closed early than this are synced with one `syncfs(2)` at commit (Linux).
const SYNCFS_FILES: usize = 64;
const MANIFEST: &str = "manifest.json";

/// FNV-1a 64-bit offset basis (the checksum of no bytes).
pub const FNV_OFFSET: u64 = 0xcbf2_9ce4_8422_2325;

/// Continues an FNV-1a 64 checksum over `bytes`.
pub fn fnv1a(mut state: u64, bytes: &[u8]) -> u64 {
    for &b in bytes {
        state ^= b as u64;
        state = state.wrapping_mul(FNV_PRIME);
    }
    state
}

/// Multiplier of FNV-1a 64.
const FNV_PRIME: u64 = 0x0000_0100_0000_01b3;

/// Continues the version-3 checksum over whole records of `record_bytes` bytes each:
/// FNV-1a 64 over each record's little-endian 8-byte words, then over its remaining bytes
/// one by one. One multiply per 8 bytes instead of per byte: the byte-wise checksum of
/// version 2 is a chain of dependent multiplies, about 5% of tracing time on the thread
/// that writes the hits. Every multiply is a bijection, so a change confined to one word
/// always changes the result. Appends are whole records, so the checksum of a file does
/// not depend on how its records were split into appends.
pub fn record_words_checksum(mut state: u64, bytes: &[u8], record_bytes: usize) -> u64 {
    // Guard: a zero record size would never advance; treat the bytes as one record.
    let rb = if record_bytes == 0 {
        bytes.len().max(1)
    } else {
        record_bytes
    };
    for record in bytes.chunks(rb) {
        let mut words = record.chunks_exact(8);
        for w in &mut words {
            let w: [u8; 8] = w.try_into().unwrap_or([0; 8]);
            state = (state ^ u64::from_le_bytes(w)).wrapping_mul(FNV_PRIME);
        }
        for &b in words.remainder() {
            state = (state ^ b as u64).wrapping_mul(FNV_PRIME);
        }
    }
    state
}

/// The checksum of a store of format `version` continued over `bytes` (whole records).
fn continue_checksum(version: u32, state: u64, bytes: &[u8], record_bytes: usize) -> u64 {
    if version >= 3 {
        record_words_checksum(state, bytes, record_bytes)
    } else {
        fnv1a(state, bytes)
    }
}

/// Committed state of one surface's file.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub struct SurfaceEntry {
    /// Records committed.
    pub count: u64,
    /// Checksum of the committed records ([`record_words_checksum`] in version 3,
    /// [`fnv1a`] in version 2), from [`FNV_OFFSET`].
    pub checksum: u64,
}

/// The manifest: what is committed.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Manifest {
    /// Format version ([`OLDEST_VERSION`] to [`FORMAT_VERSION`]).
    pub version: u32,
    /// The caller's identity of what the hits belong to (e.g. a hash of the scene and the
    /// trace parameters): a store opened with another tag is refused.
    pub tag: String,
    /// Bytes per record.
    pub record_bytes: u32,
    /// Batches committed so far.
    pub batches: u64,
    /// Photons emitted so far, per light (the m_i of PAPER-NOTES.md formula 1).
    pub emitted: Vec<u64>,
    /// Per surface: committed records and checksum.
    pub surfaces: Vec<SurfaceEntry>,
}

/// The hit files of one scene.
pub struct HitStore {
    dir: PathBuf,
    meta: Vec<[f64; 4]>,
    manifest: Manifest,
    /// Uncommitted appends: surface -> (records, checksum) including the committed part.
    pending: HashMap<u32, SurfaceEntry>,
    open: HashMap<u32, File>,
    /// Surfaces appended to whose files were closed early, not yet synced: they are synced
    /// once at commit. Syncing on every eviction made a 13,781-surface scene spend half its
    /// trace time in fsync.
    closed_early: Vec<u32>,
}

impl HitStore {
    /// Opens the store in `dir`, creating it if needed, for `meta.len()` surfaces (one
    /// metadata quadruple each) and `lights` lights. Uncommitted tails of an interrupted
    /// batch are truncated and stale headers repaired.
    ///
    /// # Errors
    /// I/O errors, or [`StorageError::Corrupt`] when the stored manifest has other dimensions
    /// or a file is shorter than its committed count.
    pub fn open(
        dir: &Path,
        tag: &str,
        meta: Vec<[f64; 4]>,
        lights: usize,
        record_bytes: usize,
    ) -> Result<HitStore, StorageError> {
        fs::create_dir_all(dir).map_err(io_err(dir))?;
        let mpath = dir.join(MANIFEST);
        let manifest = if mpath.exists() {
            let text = fs::read(&mpath).map_err(io_err(&mpath))?;
            let m: Manifest = serde_json::from_slice(&text).map_err(|e| StorageError::Corrupt {
                path: mpath.display().to_string(),
                message: format!("unreadable manifest: {e}"),
            })?;
            if m.tag != tag {
                return Err(StorageError::Corrupt {
                    path: mpath.display().to_string(),
                    message: format!(
                        "the hits belong to '{}', not to '{tag}' (another scene or other trace \
                         parameters)",
                        m.tag
                    ),
                });
            }
            if !(OLDEST_VERSION..=FORMAT_VERSION).contains(&m.version)
                || m.record_bytes as usize != record_bytes
                || m.surfaces.len() != meta.len()
                || m.emitted.len() != lights
            {
                return Err(StorageError::Corrupt {
                    path: mpath.display().to_string(),
                    message: format!(
                        "manifest is for {} surfaces, {} lights, {}-byte records (version {}); \
                         opened for {}, {lights}, {record_bytes}",
                        m.surfaces.len(),
                        m.emitted.len(),
                        m.record_bytes,
                        m.version,
                        meta.len()
                    ),
                });
            }
            m
        } else {
            Manifest {
                version: FORMAT_VERSION,
                tag: tag.to_string(),
                record_bytes: record_bytes as u32,
                batches: 0,
                emitted: vec![0; lights],
                surfaces: vec![
                    SurfaceEntry {
                        count: 0,
                        checksum: FNV_OFFSET,
                    };
                    meta.len()
                ],
            }
        };
        let store = HitStore {
            dir: dir.to_path_buf(),
            meta,
            manifest,
            pending: HashMap::new(),
            open: HashMap::new(),
            closed_early: Vec::new(),
        };
        store.recover()?;
        if !mpath.exists() {
            store.write_manifest()?;
        }
        Ok(store)
    }

    /// Truncates every file to its committed length and rewrites stale headers.
    fn recover(&self) -> Result<(), StorageError> {
        for (i, e) in self.manifest.surfaces.iter().enumerate() {
            let path = self.path(i as u32);
            if !path.exists() {
                if e.count > 0 {
                    return Err(StorageError::Corrupt {
                        path: path.display().to_string(),
                        message: format!("missing, but {} records are committed", e.count),
                    });
                }
                continue;
            }
            let want = HEADER_BYTES as u64 + e.count * self.manifest.record_bytes as u64;
            let f = OpenOptions::new()
                .read(true)
                .write(true)
                .open(&path)
                .map_err(io_err(&path))?;
            let len = f.metadata().map_err(io_err(&path))?.len();
            if len < want {
                return Err(StorageError::Corrupt {
                    path: path.display().to_string(),
                    message: format!("{len} bytes, but {want} are committed"),
                });
            }
            if len > want {
                f.set_len(want).map_err(io_err(&path))?;
            }
            self.write_header(&f, i as u32, *e, &path)?;
            f.sync_all().map_err(io_err(&path))?;
        }
        Ok(())
    }

    fn path(&self, surface: u32) -> PathBuf {
        self.dir.join(format!("s{surface:07}.hits"))
    }

    fn write_header(
        &self,
        mut f: &File,
        surface: u32,
        e: SurfaceEntry,
        path: &Path,
    ) -> Result<(), StorageError> {
        let mut h = Vec::with_capacity(HEADER_BYTES);
        h.extend_from_slice(MAGIC);
        h.extend_from_slice(&self.manifest.version.to_le_bytes());
        h.extend_from_slice(&surface.to_le_bytes());
        h.extend_from_slice(&self.manifest.record_bytes.to_le_bytes());
        h.extend_from_slice(&0u32.to_le_bytes());
        h.extend_from_slice(&e.count.to_le_bytes());
        h.extend_from_slice(&e.checksum.to_le_bytes());
        for x in self.meta[surface as usize] {
            h.extend_from_slice(&x.to_le_bytes());
        }
        debug_assert_eq!(h.len(), HEADER_BYTES);
        f.seek(SeekFrom::Start(0)).map_err(io_err(path))?;
        f.write_all(&h).map_err(io_err(path))
    }

    fn write_manifest(&self) -> Result<(), StorageError> {
        let path = self.dir.join(MANIFEST);
        let text = serde_json::to_vec(&self.manifest).map_err(|e| StorageError::Corrupt {
            path: path.display().to_string(),
            message: e.to_string(),
        })?;
        write_atomic(&path, &text).map_err(io_err(&path))
    }

    /// The committed manifest.
    pub fn manifest(&self) -> &Manifest {
        &self.manifest
    }

    /// Photons emitted so far per light (committed).
    pub fn emitted(&self) -> &[u64] {
        &self.manifest.emitted
    }

    /// Appends `records` (a multiple of the record size) to `surface`'s file, uncommitted.
    ///
    /// # Errors
    /// I/O errors; [`StorageError::Corrupt`] for a wrong length or surface index.
    pub fn append(&mut self, surface: u32, records: &[u8]) -> Result<(), StorageError> {
        let rb = self.manifest.record_bytes as usize;
        let path = self.path(surface);
        if surface as usize >= self.manifest.surfaces.len() || !records.len().is_multiple_of(rb) {
            return Err(StorageError::Corrupt {
                path: path.display().to_string(),
                message: format!(
                    "append of {} bytes to surface {surface} of {}",
                    records.len(),
                    self.manifest.surfaces.len()
                ),
            });
        }
        if records.is_empty() {
            return Ok(());
        }
        if !self.open.contains_key(&surface) {
            if self.open.len() >= MAX_OPEN {
                self.close_open()?;
            }
            let f = OpenOptions::new()
                .read(true)
                .write(true)
                .create(true)
                .truncate(false)
                .open(&path)
                .map_err(io_err(&path))?;
            let committed = self.manifest.surfaces[surface as usize];
            if f.metadata().map_err(io_err(&path))?.len() == 0 {
                self.write_header(&f, surface, committed, &path)?;
            }
            self.open.insert(surface, f);
        }
        let entry = self
            .pending
            .entry(surface)
            .or_insert(self.manifest.surfaces[surface as usize]);
        let at = HEADER_BYTES as u64 + entry.count * rb as u64;
        let mut f = &self.open[&surface];
        f.seek(SeekFrom::Start(at)).map_err(io_err(&path))?;
        f.write_all(records).map_err(io_err(&path))?;
        entry.count += (records.len() / rb) as u64;
        entry.checksum = continue_checksum(self.manifest.version, entry.checksum, records, rb);
        Ok(())
    }

    /// Closes every open file without syncing it (eviction: [`HitStore::commit`] syncs).
    fn close_open(&mut self) -> Result<(), StorageError> {
        for (s, _f) in self.open.drain() {
            self.closed_early.push(s);
        }
        Ok(())
    }

    /// Makes every appended record durable: the open files are synced, and the files closed
    /// early are synced once each; beyond [`SYNCFS_FILES`] of those, one `syncfs(2)` of the
    /// store's file system does it in one call on Linux.
    fn sync_appended(&mut self) -> Result<(), StorageError> {
        for f in self.open.values() {
            f.sync_all().map_err(io_err(&self.dir))?;
        }
        self.open.clear();
        self.closed_early.sort_unstable();
        self.closed_early.dedup();
        #[cfg(target_os = "linux")]
        if self.closed_early.len() > SYNCFS_FILES {
            let d = File::open(&self.dir).map_err(io_err(&self.dir))?;
            use std::os::fd::AsRawFd;
            // SAFETY: syncfs takes an open descriptor, which `d` holds for the call.
            if unsafe { libc::syncfs(d.as_raw_fd()) } != 0 {
                return Err(io_err(&self.dir)(std::io::Error::last_os_error()));
            }
            return Ok(());
        }
        for &s in &self.closed_early {
            let path = self.path(s);
            // fsync flushes the file's data whatever mode it was opened in.
            File::open(&path)
                .and_then(|f| f.sync_all())
                .map_err(io_err(&path))?;
        }
        Ok(())
    }

    /// Commits the appended records and adds `emitted` photons per light: files are synced,
    /// then the manifest is replaced atomically, then headers are updated.
    ///
    /// # Errors
    /// I/O errors; the store then still holds the previous committed state.
    pub fn commit(&mut self, emitted: &[u64]) -> Result<(), StorageError> {
        self.sync_appended()?;
        let mut next = self.manifest.clone();
        for (s, e) in &self.pending {
            next.surfaces[*s as usize] = *e;
        }
        for (m, add) in next.emitted.iter_mut().zip(emitted) {
            *m += add;
        }
        next.batches += 1;
        let previous = std::mem::replace(&mut self.manifest, next);
        if let Err(e) = self.write_manifest() {
            self.manifest = previous;
            return Err(e);
        }
        let touched: Vec<u32> = self.pending.keys().copied().collect();
        self.pending.clear();
        self.closed_early.clear();
        for s in touched {
            let path = self.path(s);
            let f = OpenOptions::new()
                .write(true)
                .open(&path)
                .map_err(io_err(&path))?;
            self.write_header(&f, s, self.manifest.surfaces[s as usize], &path)?;
        }
        Ok(())
    }

    /// Discards the appended records of the running batch.
    ///
    /// # Errors
    /// I/O errors while truncating.
    pub fn abort(&mut self) -> Result<(), StorageError> {
        self.open.clear();
        self.pending.clear();
        self.closed_early.clear();
        self.recover()
    }

    /// The committed records of `surface`, checked against the manifest's checksum.
    ///
    /// # Errors
    /// I/O errors; [`StorageError::Corrupt`] when the file is short or its checksum differs.
    pub fn read(&self, surface: u32) -> Result<Vec<u8>, StorageError> {
        let e = self.manifest.surfaces[surface as usize];
        if e.count == 0 {
            return Ok(Vec::new());
        }
        let path = self.path(surface);
        let n = e.count as usize * self.manifest.record_bytes as usize;
        let mut f = File::open(&path).map_err(io_err(&path))?;
        f.seek(SeekFrom::Start(HEADER_BYTES as u64))
            .map_err(io_err(&path))?;
        let mut buf = vec![0; n];
        f.read_exact(&mut buf).map_err(io_err(&path))?;
        let rb = self.manifest.record_bytes as usize;
        if continue_checksum(self.manifest.version, FNV_OFFSET, &buf, rb) != e.checksum {
            return Err(StorageError::Corrupt {
                path: path.display().to_string(),
                message: "checksum mismatch".into(),
            });
        }
        Ok(buf)
    }

    /// Total size of the committed hit files, bytes (headers included).
    pub fn bytes(&self) -> u64 {
        self.manifest
            .surfaces
            .iter()
            .filter(|e| e.count > 0)
            .map(|e| HEADER_BYTES as u64 + e.count * self.manifest.record_bytes as u64)
            .sum()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn tmp(name: &str) -> PathBuf {
        let d =
            std::env::temp_dir().join(format!("photonstore-hits-{name}-{}", std::process::id()));
        let _ = fs::remove_dir_all(&d);
        d
    }

    #[test]
    fn committed_batches_survive_and_uncommitted_ones_vanish() {
        let dir = tmp("commit");
        let meta = vec![[0.0, 0.0, 1.0, 1.0]; 3];
        {
            let mut s = HitStore::open(&dir, "t", meta.clone(), 2, 4).unwrap();
            s.append(0, &[1, 2, 3, 4, 5, 6, 7, 8]).unwrap();
            s.append(2, &[9, 9, 9, 9]).unwrap();
            s.commit(&[10, 5]).unwrap();
            // An interrupted batch: appended, never committed.
            s.append(0, &[7, 7, 7, 7]).unwrap();
            s.append(1, &[8, 8, 8, 8]).unwrap();
        }
        let s = HitStore::open(&dir, "t", meta.clone(), 2, 4).unwrap();
        assert_eq!(s.emitted(), &[10, 5]);
        assert_eq!(s.read(0).unwrap(), vec![1, 2, 3, 4, 5, 6, 7, 8]);
        assert!(s.read(1).unwrap().is_empty());
        assert_eq!(s.read(2).unwrap(), vec![9, 9, 9, 9]);
        assert_eq!(
            fs::metadata(dir.join("s0000000.hits")).unwrap().len(),
            HEADER_BYTES as u64 + 8
        );
        assert_eq!(s.manifest().batches, 1);
        // Another scene's store is refused, and so is another shape of store.
        let e = HitStore::open(&dir, "u", meta.clone(), 2, 4).err().unwrap();
        assert!(e.to_string().contains("belong"), "{e}");
        let e = HitStore::open(&dir, "t", meta, 3, 4).err().unwrap();
        assert!(e.to_string().contains("manifest"), "{e}");
        fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn more_surfaces_than_open_files_commit_and_read_back() {
        // 700 surfaces appended twice each in one batch: files are evicted unsynced (more
        // than SYNCFS_FILES of them, so commit takes the syncfs path on Linux) and reopened.
        let dir = tmp("evict");
        let n = 700u32;
        let meta = vec![[0.0, 0.0, 1.0, 1.0]; n as usize];
        {
            let mut s = HitStore::open(&dir, "t", meta.clone(), 1, 4).unwrap();
            for round in 0..2u8 {
                for i in 0..n {
                    s.append(i, &[round, (i % 251) as u8, 1, 2]).unwrap();
                }
            }
            s.commit(&[n as u64]).unwrap();
            // An uncommitted tail across evictions vanishes too.
            for i in 0..n {
                s.append(i, &[9; 4]).unwrap();
            }
        }
        let s = HitStore::open(&dir, "t", meta, 1, 4).unwrap();
        for i in 0..n {
            assert_eq!(
                s.read(i).unwrap(),
                vec![0, (i % 251) as u8, 1, 2, 1, (i % 251) as u8, 1, 2],
                "surface {i}"
            );
        }
        fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn the_word_checksum_ignores_how_records_are_split_and_sees_every_bit() {
        let bytes: Vec<u8> = (0..16 * 37).map(|i| (i * 31 % 251) as u8).collect();
        let whole = record_words_checksum(FNV_OFFSET, &bytes, 16);
        let mut split = FNV_OFFSET;
        for part in [&bytes[..16], &bytes[16..160], &bytes[160..]] {
            split = record_words_checksum(split, part, 16);
        }
        assert_eq!(whole, split);
        // Records of a size that is no multiple of 8 (words, then the tail bytes).
        let odd = record_words_checksum(FNV_OFFSET, &bytes[..12 * 5], 12);
        let odd_split = record_words_checksum(
            record_words_checksum(FNV_OFFSET, &bytes[..24], 12),
            &bytes[24..60],
            12,
        );
        assert_eq!(odd, odd_split);
        // Every single-bit change is seen, and it differs from the byte-wise FNV-1a.
        for bit in 0..bytes.len() * 8 {
            let mut b = bytes.clone();
            b[bit / 8] ^= 1 << (bit % 8);
            assert_ne!(
                record_words_checksum(FNV_OFFSET, &b, 16),
                whole,
                "bit {bit}"
            );
        }
        assert_ne!(fnv1a(FNV_OFFSET, &bytes), whole);
        // Guard: a zero record size still hashes every byte.
        assert_ne!(
            record_words_checksum(FNV_OFFSET, &bytes, 0),
            record_words_checksum(FNV_OFFSET, &bytes[1..], 0)
        );
    }

    #[test]
    fn a_version_2_store_is_read_appended_to_and_stays_version_2() {
        let dir = tmp("v2");
        let meta = vec![[0.0; 4]; 2];
        let first: Vec<u8> = (0..64).collect();
        {
            let mut s = HitStore::open(&dir, "t", meta.clone(), 1, 16).unwrap();
            assert_eq!(s.manifest().version, FORMAT_VERSION);
            s.append(0, &first).unwrap();
            s.commit(&[4]).unwrap();
        }
        // Make it the store an older photonstore wrote: version 2, byte-wise checksums.
        let mpath = dir.join(MANIFEST);
        let mut m: Manifest = serde_json::from_slice(&fs::read(&mpath).unwrap()).unwrap();
        m.version = 2;
        m.surfaces[0].checksum = fnv1a(FNV_OFFSET, &first);
        fs::write(&mpath, serde_json::to_vec(&m).unwrap()).unwrap();
        let more: Vec<u8> = (100..132).collect();
        {
            let mut s = HitStore::open(&dir, "t", meta.clone(), 1, 16).unwrap();
            assert_eq!(s.read(0).unwrap(), first);
            s.append(0, &more).unwrap();
            s.append(1, &more).unwrap();
            s.commit(&[2]).unwrap();
        }
        let s = HitStore::open(&dir, "t", meta.clone(), 1, 16).unwrap();
        assert_eq!(s.manifest().version, 2);
        assert_eq!(s.read(0).unwrap(), [first.clone(), more.clone()].concat());
        assert_eq!(s.read(1).unwrap(), more);
        assert_eq!(
            s.manifest().surfaces[0].checksum,
            fnv1a(FNV_OFFSET, &[first, more].concat())
        );
        // The file headers carry the store's version.
        let h = fs::read(dir.join("s0000001.hits")).unwrap();
        assert_eq!(u32::from_le_bytes([h[8], h[9], h[10], h[11]]), 2);
        // Damage is still detected in the old format.
        let p = dir.join("s0000000.hits");
        let mut bytes = fs::read(&p).unwrap();
        bytes[HEADER_BYTES + 70] ^= 0x10;
        fs::write(&p, &bytes).unwrap();
        assert!(s.read(0).unwrap_err().to_string().contains("checksum"));
        // A version this build does not know is refused.
        m.version = 1;
        fs::write(&mpath, serde_json::to_vec(&m).unwrap()).unwrap();
        let e = HitStore::open(&dir, "t", meta, 1, 16).err().unwrap();
        assert!(e.to_string().contains("version 1"), "{e}");
        fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn damaged_files_are_detected() {
        let dir = tmp("damage");
        let meta = vec![[0.0; 4]];
        let mut s = HitStore::open(&dir, "t", meta.clone(), 1, 4).unwrap();
        s.append(0, &[1, 2, 3, 4]).unwrap();
        s.commit(&[1]).unwrap();
        let p = dir.join("s0000000.hits");
        let mut bytes = fs::read(&p).unwrap();
        bytes[HEADER_BYTES] ^= 0xff;
        fs::write(&p, &bytes).unwrap();
        let e = s.read(0).unwrap_err();
        assert!(e.to_string().contains("checksum"), "{e}");
        // A truncated file is refused on open.
        fs::write(&p, &bytes[..HEADER_BYTES]).unwrap();
        let e = HitStore::open(&dir, "t", meta, 1, 4).err().unwrap();
        assert!(e.to_string().contains("committed"), "{e}");
        fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn abort_discards_the_running_batch_and_many_files_work() {
        let dir = tmp("abort");
        let meta = vec![[0.0; 4]; 600];
        let mut s = HitStore::open(&dir, "t", meta, 1, 4).unwrap();
        for i in 0..600u32 {
            s.append(i, &i.to_le_bytes()).unwrap();
        }
        s.commit(&[600]).unwrap();
        s.append(5, &[0; 4]).unwrap();
        s.abort().unwrap();
        for i in 0..600u32 {
            assert_eq!(s.read(i).unwrap(), i.to_le_bytes());
        }
        assert_eq!(s.bytes(), 600 * (HEADER_BYTES as u64 + 4));
        fs::remove_dir_all(&dir).unwrap();
    }
}
