//! Encoded images of recent requests, so that a repeated request (the same scene version and
//! the same normalised query: a shared link, a thumbnail, a viewer returning to a camera) is
//! answered without rendering again.
//!
//! Safe because rendering is deterministic: a request names its seed (default 1) and every
//! pixel draws from the stream of (seed, pixel), so the cached bytes are exactly what a new
//! render would return (`tests/http_api.rs` checks this). A new solution version is a new
//! key; old entries age out by least-recent use under a byte budget
//! ([`crate::http::Limits::image_cache_bytes`], 0 disables the cache).

use std::collections::HashMap;
use std::sync::Mutex;

use axum::body::Bytes;

/// The query pairs of `raw` sorted and joined by `&` (empty pairs dropped): the same request
/// whatever the order of its parameters (the cache key and the ETag both use it).
pub fn normalized_query(raw: &str) -> String {
    let mut pairs: Vec<&str> = raw.split('&').filter(|s| !s.is_empty()).collect();
    pairs.sort_unstable();
    pairs.join("&")
}

/// One cached response body and its content type.
#[derive(Clone)]
pub struct CachedImage {
    /// The encoded image.
    pub body: Bytes,
    /// Its `Content-Type`.
    pub content_type: &'static str,
}

struct Entry {
    image: CachedImage,
    last_used: u64,
}

#[derive(Default)]
struct Inner {
    map: HashMap<String, Entry>,
    bytes: usize,
    clock: u64,
}

/// A byte-bounded least-recently-used map from request keys to encoded images.
pub struct ImageCache {
    capacity: usize,
    inner: Mutex<Inner>,
}

impl ImageCache {
    /// An empty cache holding at most `capacity` bytes of images.
    pub fn new(capacity: usize) -> ImageCache {
        ImageCache {
            capacity,
            inner: Mutex::new(Inner::default()),
        }
    }

    /// The key of a request: scene, solution version and the query pairs sorted (so that
    /// the order of the parameters does not matter). The full text, not a hash: two
    /// requests share an entry only when they are the same request.
    pub fn key(id: &str, version: u64, raw_query: &str) -> String {
        format!("{id}\n{version}\n{}", normalized_query(raw_query))
    }

    /// The cached image of `key`, marking it recently used.
    pub fn get(&self, key: &str) -> Option<CachedImage> {
        let mut g = self.inner.lock().unwrap_or_else(|p| p.into_inner());
        g.clock += 1;
        let now = g.clock;
        g.map.get_mut(key).map(|e| {
            e.last_used = now;
            e.image.clone()
        })
    }

    /// Stores `image` under `key`, evicting the least recently used entries beyond the
    /// capacity. An image larger than the whole capacity is not stored.
    pub fn put(&self, key: String, image: CachedImage) {
        let size = image.body.len() + key.len();
        if size > self.capacity {
            return;
        }
        let mut g = self.inner.lock().unwrap_or_else(|p| p.into_inner());
        g.clock += 1;
        let last_used = g.clock;
        if let Some(old) = g.map.insert(key.clone(), Entry { image, last_used }) {
            g.bytes -= old.image.body.len() + key.len();
        }
        g.bytes += size;
        while g.bytes > self.capacity {
            // O(entries) per eviction: a few hundred entries at the default budget.
            let Some(oldest) = g
                .map
                .iter()
                .min_by_key(|(_, e)| e.last_used)
                .map(|(k, _)| k.clone())
            else {
                break;
            };
            if let Some(e) = g.map.remove(&oldest) {
                g.bytes -= e.image.body.len() + oldest.len();
            }
        }
    }

    /// Forgets every image of scene `id` (when it is deleted).
    pub fn remove_scene(&self, id: &str) {
        let mut g = self.inner.lock().unwrap_or_else(|p| p.into_inner());
        let prefix = format!("{id}\n");
        let mut freed = 0;
        g.map.retain(|k, e| {
            let keep = !k.starts_with(&prefix);
            if !keep {
                freed += e.image.body.len() + k.len();
            }
            keep
        });
        g.bytes -= freed;
    }

    /// Bytes held (images plus keys).
    pub fn bytes(&self) -> usize {
        self.inner.lock().unwrap_or_else(|p| p.into_inner()).bytes
    }

    /// Entries held.
    pub fn len(&self) -> usize {
        self.inner
            .lock()
            .unwrap_or_else(|p| p.into_inner())
            .map
            .len()
    }

    /// Whether nothing is held.
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn img(n: usize) -> CachedImage {
        CachedImage {
            body: Bytes::from(vec![7u8; n]),
            content_type: "image/png",
        }
    }

    #[test]
    fn keys_ignore_parameter_order_but_not_values_or_versions() {
        let a = ImageCache::key("s", 1, "eye=1,2,3&look=0,0,0");
        assert_eq!(a, ImageCache::key("s", 1, "look=0,0,0&eye=1,2,3&"));
        assert_ne!(a, ImageCache::key("s", 2, "eye=1,2,3&look=0,0,0"));
        assert_ne!(a, ImageCache::key("s", 1, "eye=1,2,4&look=0,0,0"));
        assert_ne!(a, ImageCache::key("t", 1, "eye=1,2,3&look=0,0,0"));
    }

    #[test]
    fn evicts_least_recently_used_within_the_budget() {
        let c = ImageCache::new(3000);
        c.put("a".into(), img(1000));
        c.put("b".into(), img(1000));
        assert!(c.get("a").is_some()); // b is now the oldest
        c.put("c".into(), img(1000)); // 3003 bytes > 3000: b goes
        assert!(c.get("b").is_none());
        assert!(c.get("a").is_some() && c.get("c").is_some());
        assert!(c.bytes() <= 3000, "{}", c.bytes());
        // Replacing a key does not double-count it.
        c.put("a".into(), img(500));
        assert_eq!(c.bytes(), 500 + 1 + 1000 + 1);
        // Too large for the whole budget: not stored, nothing evicted.
        c.put("huge".into(), img(5000));
        assert!(c.get("huge").is_none());
        assert_eq!(c.len(), 2);
        // A zero budget stores nothing.
        let off = ImageCache::new(0);
        off.put("a".into(), img(1));
        assert!(off.is_empty());
    }

    #[test]
    fn removing_a_scene_frees_its_images_only() {
        let c = ImageCache::new(1 << 20);
        c.put(ImageCache::key("s1", 1, "a=1"), img(10));
        c.put(ImageCache::key("s1", 2, "a=1"), img(10));
        c.put(ImageCache::key("s10", 1, "a=1"), img(10));
        c.remove_scene("s1");
        assert_eq!(c.len(), 1);
        assert!(c.get(&ImageCache::key("s10", 1, "a=1")).is_some());
        assert_eq!(c.bytes(), 10 + ImageCache::key("s10", 1, "a=1").len());
    }
}
