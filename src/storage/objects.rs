//! The object store of the scale-out mode (`--store s3://bucket/prefix` or
//! `--store file:///folder`): the source of truth for every blob of a scene (its JSON, hit
//! files, function files and manifests), through the `object_store` crate.
//!
//! A process never works on the store directly: it mirrors what a version consists of into
//! a local folder laid out exactly as the embedded mode's solution folder
//! (`storage::solution`), works there with the same code, and publishes what changed as new
//! objects. The rules that keep readers safe:
//!
//! - an object is never overwritten: a changed file is uploaded under a key no earlier
//!   version used (its job and attempt are in the key), an unchanged one keeps its key;
//! - a version is the list of its objects ([`ObjectEntry`], with length and checksums),
//!   stored in the database row that publishes it, written only after every object exists;
//! - a download is checked against the entry's length and checksums before it is renamed
//!   into place, so a local folder only ever holds complete, verified files.

use std::path::{Path, PathBuf};
use std::sync::Arc;

use futures_util::StreamExt;
use object_store::aws::AmazonS3Builder;
use object_store::buffered::BufWriter;
use object_store::local::LocalFileSystem;
use object_store::path::Path as Key;
use object_store::prefix::PrefixStore;
use object_store::{ObjectStore, ObjectStoreExt};
use serde::{Deserialize, Serialize};
use tokio::io::{AsyncReadExt, AsyncWriteExt};

use super::StorageError;
use super::error::io_error;
use super::hits::{FNV_OFFSET, fnv1a};

/// One file of a version: where it lies in a solution folder and which object holds it.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct ObjectEntry {
    /// Path relative to the solution folder (`hits/s0000003.hits`), `/`-separated.
    pub path: String,
    /// The object's key in the store.
    pub key: String,
    /// Length, bytes.
    pub bytes: u64,
    /// CRC-32 of the content.
    pub crc32: u32,
    /// FNV-1a 64 of the content (with the CRC, 96 bits tell unchanged files apart).
    pub fnv64: u64,
}

/// The object store (cheap to clone).
#[derive(Clone, Debug)]
pub struct Blobs {
    store: Arc<dyn ObjectStore>,
    url: String,
}

/// Counts of what a transfer moved.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize)]
pub struct Transfer {
    /// Objects moved.
    pub objects: u64,
    /// Bytes moved.
    pub bytes: u64,
}

fn objects_error(e: impl std::fmt::Display) -> StorageError {
    StorageError::Objects(e.to_string())
}

impl Blobs {
    /// Opens the store at `url`: `s3://bucket[/prefix]` (endpoint, region and credentials
    /// from the `AWS_*` environment variables: `AWS_ENDPOINT_URL`, `AWS_REGION`,
    /// `AWS_ACCESS_KEY_ID`, `AWS_SECRET_ACCESS_KEY`, and `AWS_ALLOW_HTTP=true` for a local
    /// server) or `file:///folder` (a folder shared by the processes, created if missing).
    ///
    /// # Errors
    /// [`StorageError::Objects`] for an unknown scheme or a store that cannot be built.
    pub fn open(url: &str) -> Result<Blobs, StorageError> {
        let store: Arc<dyn ObjectStore> = if let Some(rest) = url.strip_prefix("s3://") {
            let (bucket, prefix) = rest.split_once('/').unwrap_or((rest, ""));
            if bucket.is_empty() {
                return Err(objects_error(format!("{url}: no bucket name")));
            }
            let s3 = AmazonS3Builder::from_env()
                .with_bucket_name(bucket)
                .build()
                .map_err(|e| objects_error(format!("{url}: {e}")))?;
            let prefix = prefix.trim_matches('/');
            if prefix.is_empty() {
                Arc::new(s3)
            } else {
                Arc::new(PrefixStore::new(s3, prefix))
            }
        } else if let Some(folder) = url.strip_prefix("file://") {
            let folder = PathBuf::from(folder);
            std::fs::create_dir_all(&folder).map_err(io_error(&folder))?;
            Arc::new(
                LocalFileSystem::new_with_prefix(&folder)
                    .map_err(|e| objects_error(format!("{url}: {e}")))?,
            )
        } else {
            return Err(objects_error(format!(
                "{url}: the store is s3://bucket/prefix or file:///folder"
            )));
        };
        Ok(Blobs {
            store,
            url: url.to_string(),
        })
    }

    /// The URL the store was opened with.
    pub fn url(&self) -> &str {
        &self.url
    }

    /// The key prefix of scene `id`'s objects.
    pub fn scene_prefix(id: &str) -> String {
        format!("scenes/{id}")
    }

    /// Checks that the store answers (a listing of one scene prefix).
    ///
    /// # Errors
    /// [`StorageError::Objects`].
    pub async fn ping(&self) -> Result<(), StorageError> {
        let prefix = Key::from("scenes");
        let mut list = self.store.list(Some(&prefix));
        if let Some(r) = list.next().await {
            r.map_err(objects_error)?;
        }
        Ok(())
    }

    /// Uploads the file `file` as the object `key` (multipart past a few MiB) and returns
    /// its entry for `path`.
    ///
    /// # Errors
    /// I/O errors reading the file, [`StorageError::Objects`].
    pub async fn put_file(
        &self,
        file: &Path,
        path: &str,
        key: &str,
    ) -> Result<ObjectEntry, StorageError> {
        let mut f = tokio::fs::File::open(file).await.map_err(io_error(file))?;
        let mut out = BufWriter::new(self.store.clone(), Key::from(key));
        let (mut crc, mut fnv, mut bytes) = (crc32fast::Hasher::new(), FNV_OFFSET, 0u64);
        let mut buf = vec![0u8; 1 << 20];
        loop {
            let n = f.read(&mut buf).await.map_err(io_error(file))?;
            if n == 0 {
                break;
            }
            crc.update(&buf[..n]);
            fnv = fnv1a(fnv, &buf[..n]);
            bytes += n as u64;
            out.write_all(&buf[..n]).await.map_err(objects_error)?;
        }
        out.shutdown().await.map_err(objects_error)?;
        Ok(ObjectEntry {
            path: path.to_string(),
            key: key.to_string(),
            bytes,
            crc32: crc.finalize(),
            fnv64: fnv,
        })
    }

    /// Downloads the object `key` to `dir/path` (through a temporary file renamed into
    /// place) and returns its entry, checked against `expect` when given.
    ///
    /// # Errors
    /// [`StorageError::Objects`]; [`StorageError::Corrupt`] when the content does not match
    /// `expect`.
    pub async fn get_file(
        &self,
        key: &str,
        dir: &Path,
        path: &str,
        expect: Option<&ObjectEntry>,
    ) -> Result<ObjectEntry, StorageError> {
        let target = dir.join(path);
        let parent = target.parent().unwrap_or(dir).to_path_buf();
        tokio::fs::create_dir_all(&parent)
            .await
            .map_err(io_error(&parent))?;
        let tmp = parent.join(format!(
            ".{}.download-{}.tmp",
            target
                .file_name()
                .map_or_else(String::new, |n| n.to_string_lossy().into_owned()),
            std::process::id()
        ));
        let got = self
            .store
            .get(&Key::from(key))
            .await
            .map_err(objects_error)?;
        let mut stream = got.into_stream();
        let mut f = tokio::fs::File::create(&tmp)
            .await
            .map_err(io_error(&tmp))?;
        let (mut crc, mut fnv, mut bytes) = (crc32fast::Hasher::new(), FNV_OFFSET, 0u64);
        while let Some(chunk) = stream.next().await {
            let chunk = chunk.map_err(objects_error)?;
            crc.update(&chunk);
            fnv = fnv1a(fnv, &chunk);
            bytes += chunk.len() as u64;
            f.write_all(&chunk).await.map_err(io_error(&tmp))?;
        }
        f.sync_all().await.map_err(io_error(&tmp))?;
        drop(f);
        let entry = ObjectEntry {
            path: path.to_string(),
            key: key.to_string(),
            bytes,
            crc32: crc.finalize(),
            fnv64: fnv,
        };
        if let Some(want) = expect
            && want != &entry
        {
            let _ = tokio::fs::remove_file(&tmp).await;
            return Err(StorageError::Corrupt {
                path: key.to_string(),
                message: format!(
                    "object has {} bytes, crc32 {:08x}, fnv64 {:016x}; its version lists {} \
                     bytes, crc32 {:08x}, fnv64 {:016x}",
                    entry.bytes, entry.crc32, entry.fnv64, want.bytes, want.crc32, want.fnv64
                ),
            });
        }
        tokio::fs::rename(&tmp, &target)
            .await
            .map_err(io_error(&target))?;
        Ok(entry)
    }

    /// Lays the version `entries` out in the folder `dir` (which should be empty).
    ///
    /// # Errors
    /// As [`Blobs::get_file`].
    pub async fn fetch(
        &self,
        entries: &[ObjectEntry],
        dir: &Path,
    ) -> Result<Transfer, StorageError> {
        let mut moved = Transfer::default();
        for e in entries {
            self.get_file(&e.key, dir, &e.path, Some(e)).await?;
            moved.objects += 1;
            moved.bytes += e.bytes;
        }
        Ok(moved)
    }

    /// Publishes the folder `dir`: every file whose content equals an entry of `base` (the
    /// version the folder was fetched from) keeps that entry's object; every other file is
    /// uploaded under `key_prefix/path`. Returns the new version's entries and what was
    /// uploaded. Temporary files (`.*.tmp`) are left out.
    ///
    /// # Errors
    /// I/O errors, [`StorageError::Objects`].
    pub async fn publish_dir(
        &self,
        dir: &Path,
        base: &[ObjectEntry],
        key_prefix: &str,
    ) -> Result<(Vec<ObjectEntry>, Transfer), StorageError> {
        let files = {
            let dir = dir.to_path_buf();
            tokio::task::spawn_blocking(move || list_files(&dir))
                .await
                .map_err(objects_error)??
        };
        let mut entries = Vec::with_capacity(files.len());
        let mut moved = Transfer::default();
        for rel in files {
            let file = dir.join(&rel);
            let same = {
                let (file, rel, base) = (file.clone(), rel.clone(), base.to_vec());
                tokio::task::spawn_blocking(move || unchanged(&file, &rel, &base))
                    .await
                    .map_err(objects_error)??
            };
            match same {
                Some(e) => entries.push(e),
                None => {
                    let e = self
                        .put_file(&file, &rel, &format!("{key_prefix}/{rel}"))
                        .await?;
                    moved.objects += 1;
                    moved.bytes += e.bytes;
                    entries.push(e);
                }
            }
        }
        Ok((entries, moved))
    }

    /// How many objects have keys under `prefix/`.
    ///
    /// # Errors
    /// [`StorageError::Objects`].
    pub async fn count_prefix(&self, prefix: &str) -> Result<u64, StorageError> {
        let p = Key::from(prefix);
        let mut list = self.store.list(Some(&p));
        let mut n = 0;
        while let Some(m) = list.next().await {
            m.map_err(objects_error)?;
            n += 1;
        }
        Ok(n)
    }

    /// Deletes every object whose key starts with `prefix/`; returns how many.
    ///
    /// # Errors
    /// [`StorageError::Objects`].
    pub async fn delete_prefix(&self, prefix: &str) -> Result<u64, StorageError> {
        let p = Key::from(prefix);
        let keys: Vec<_> = self
            .store
            .list(Some(&p))
            .filter_map(|m| async move { m.ok().map(|m| Ok::<_, object_store::Error>(m.location)) })
            .boxed()
            .collect()
            .await;
        let n = keys.len() as u64;
        let mut deleted = self
            .store
            .delete_stream(futures_util::stream::iter(keys).boxed());
        while let Some(r) = deleted.next().await {
            match r {
                Ok(_) | Err(object_store::Error::NotFound { .. }) => {}
                Err(e) => return Err(objects_error(e)),
            }
        }
        Ok(n)
    }

    /// Deletes the objects of `entries` whose keys start with `key_prefix/` (what one
    /// attempt uploaded, when it could not publish).
    ///
    /// # Errors
    /// [`StorageError::Objects`].
    pub async fn delete_uploaded(
        &self,
        entries: &[ObjectEntry],
        key_prefix: &str,
    ) -> Result<(), StorageError> {
        let own = format!("{key_prefix}/");
        for e in entries.iter().filter(|e| e.key.starts_with(&own)) {
            match self.store.delete(&Key::from(e.key.as_str())).await {
                Ok(()) | Err(object_store::Error::NotFound { .. }) => {}
                Err(err) => return Err(objects_error(err)),
            }
        }
        Ok(())
    }
}

/// The files under `dir`, relative and `/`-separated, sorted; temporary files left out.
fn list_files(dir: &Path) -> Result<Vec<String>, StorageError> {
    fn walk(root: &Path, at: &Path, out: &mut Vec<String>) -> Result<(), StorageError> {
        for e in std::fs::read_dir(at).map_err(io_error(at))? {
            let e = e.map_err(io_error(at))?;
            let t = e.file_type().map_err(io_error(&e.path()))?;
            let name = e.file_name().to_string_lossy().into_owned();
            if t.is_dir() {
                walk(root, &e.path(), out)?;
            } else if t.is_file() && !(name.starts_with('.') && name.ends_with(".tmp")) {
                let rel = e.path();
                let rel = rel.strip_prefix(root).unwrap_or(&rel);
                let parts: Vec<String> = rel
                    .components()
                    .map(|c| c.as_os_str().to_string_lossy().into_owned())
                    .collect();
                out.push(parts.join("/"));
            }
        }
        Ok(())
    }
    let mut out = Vec::new();
    walk(dir, dir, &mut out)?;
    out.sort();
    Ok(out)
}

/// The entry of `base` for `rel` when `file` still has its content.
fn unchanged(
    file: &Path,
    rel: &str,
    base: &[ObjectEntry],
) -> Result<Option<ObjectEntry>, StorageError> {
    let Some(b) = base.iter().find(|e| e.path == rel) else {
        return Ok(None);
    };
    let meta = std::fs::metadata(file).map_err(io_error(file))?;
    if meta.len() != b.bytes {
        return Ok(None);
    }
    let mut f = std::fs::File::open(file).map_err(io_error(file))?;
    let (mut crc, mut fnv) = (crc32fast::Hasher::new(), FNV_OFFSET);
    let mut buf = vec![0u8; 1 << 20];
    loop {
        let n = std::io::Read::read(&mut f, &mut buf).map_err(io_error(file))?;
        if n == 0 {
            break;
        }
        crc.update(&buf[..n]);
        fnv = fnv1a(fnv, &buf[..n]);
    }
    Ok((crc.finalize() == b.crc32 && fnv == b.fnv64).then(|| b.clone()))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[tokio::test]
    async fn a_published_folder_keeps_unchanged_objects_and_fetches_back_byte_identical() {
        let root = std::env::temp_dir().join(format!("photonstore-objects-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&root);
        let blobs = Blobs::open(&format!("file://{}", root.join("store").display())).unwrap();
        let work = root.join("work");
        std::fs::create_dir_all(work.join("hits")).unwrap();
        std::fs::write(work.join("scene.json"), b"{}").unwrap();
        std::fs::write(work.join("hits/s0.hits"), vec![7u8; 3000]).unwrap();
        std::fs::write(work.join("hits/.x.1-2.tmp"), b"partial").unwrap();
        let (v1, up1) = blobs
            .publish_dir(&work, &[], "scenes/a/j1-a1")
            .await
            .unwrap();
        assert_eq!(up1.objects, 2, "{v1:?}");
        assert!(v1.iter().all(|e| !e.path.ends_with(".tmp")));
        // A new version: one file grows, one stays.
        std::fs::write(work.join("hits/s0.hits"), vec![7u8; 4000]).unwrap();
        let (v2, up2) = blobs
            .publish_dir(&work, &v1, "scenes/a/j2-a1")
            .await
            .unwrap();
        assert_eq!((up2.objects, up2.bytes), (1, 4000));
        let scene = |v: &[ObjectEntry]| v.iter().find(|e| e.path == "scene.json").cloned();
        assert_eq!(scene(&v1), scene(&v2), "an unchanged file keeps its object");
        // Both versions stay readable, byte for byte.
        for (v, len) in [(&v1, 3000), (&v2, 4000)] {
            let out = root.join(format!("out{len}"));
            blobs.fetch(v, &out).await.unwrap();
            assert_eq!(
                std::fs::read(out.join("hits/s0.hits")).unwrap(),
                vec![7u8; len]
            );
        }
        // A listed checksum that does not match is refused, and nothing is left in place.
        let mut bad = v2.clone();
        bad[0].crc32 ^= 1;
        let out = root.join("bad");
        let err = blobs.fetch(&bad, &out).await.unwrap_err();
        assert!(matches!(err, StorageError::Corrupt { .. }), "{err}");
        assert!(!out.join(&bad[0].path).exists());
        assert_eq!(blobs.delete_prefix("scenes/a").await.unwrap(), 3);
        assert!(blobs.fetch(&v1, &root.join("gone")).await.is_err());
        let _ = std::fs::remove_dir_all(&root);
    }
}
