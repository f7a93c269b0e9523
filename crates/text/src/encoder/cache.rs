//! The embedding cache: a text asked again (by one user or by many through the server) skips
//! the tokenizer and the ONNX session entirely.

use std::num::NonZeroUsize;
use std::sync::Arc;

/// A bounded least-recently-used map from cleaned text to embedding: the `lru` crate's, with
/// a capacity of 0 meaning no cache at all (nothing is kept).
pub(super) struct LruCache {
    map: Option<lru::LruCache<Arc<str>, Arc<[f32]>>>,
}

impl LruCache {
    pub(super) fn new(capacity: usize) -> Self {
        Self {
            map: NonZeroUsize::new(capacity).map(lru::LruCache::new),
        }
    }

    /// The embedding of `key`, made the most recently used.
    pub(super) fn get(&mut self, key: &str) -> Option<Arc<[f32]>> {
        self.map.as_mut()?.get(key).cloned()
    }

    /// Keeps `value` as `key`'s (the most recently used), dropping the least recently used
    /// entry when the cache is full.
    pub(super) fn put(&mut self, key: &str, value: Arc<[f32]>) {
        if let Some(map) = &mut self.map {
            map.put(Arc::from(key), value);
        }
    }

    pub(super) fn len(&self) -> usize {
        self.map.as_ref().map_or(0, |m| m.len())
    }

    pub(super) fn clear(&mut self) {
        if let Some(map) = &mut self.map {
            map.clear();
        }
    }

    /// Whether `key` is cached, without counting as a use (so tests can look at eviction).
    #[cfg(test)]
    pub(super) fn contains(&self, key: &str) -> bool {
        self.map.as_ref().is_some_and(|m| m.contains(key))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn emb(x: f32) -> Arc<[f32]> {
        Arc::from(&[x][..])
    }

    /// Past the capacity the least recently used entry goes; a `get` or a `put` counts as a
    /// use, `contains` does not.
    #[test]
    fn eviction_drops_the_least_recently_used() {
        let mut c = LruCache::new(3);
        c.put("a", emb(1.0));
        c.put("b", emb(2.0));
        c.put("c", emb(3.0));
        assert_eq!(c.get("a").as_deref(), Some(&[1.0][..])); // order now b, c, a
        assert!(c.contains("b")); // not a use
        c.put("d", emb(4.0)); // drops b
        assert_eq!(c.len(), 3);
        assert!(!c.contains("b"));
        assert!(c.contains("a") && c.contains("c") && c.contains("d"));
        c.put("c", emb(5.0)); // a new value for c, made the most recent: order a, d, c
        assert_eq!(c.len(), 3);
        c.put("e", emb(6.0)); // drops a
        assert!(!c.contains("a"));
        assert_eq!(c.get("c").as_deref(), Some(&[5.0][..]));
        assert_eq!(c.get("b"), None);
        c.clear();
        assert_eq!(c.len(), 0);
        assert!(!c.contains("c"));
    }

    #[test]
    fn capacity_zero_keeps_nothing() {
        let mut c = LruCache::new(0);
        c.put("a", emb(1.0));
        assert_eq!(c.len(), 0);
        assert_eq!(c.get("a"), None);
        assert!(!c.contains("a"));
        c.clear();
    }
}
