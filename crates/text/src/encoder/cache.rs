//! The embedding cache: a text asked again (by one user or by many through the server) skips
//! the tokenizer and the ONNX session entirely.

use std::collections::{BTreeMap, HashMap};
use std::sync::Arc;

/// A bounded least-recently-used map from cleaned text to embedding.
pub(super) struct LruCache {
    capacity: usize,
    tick: u64,
    map: HashMap<Arc<str>, (Arc<[f32]>, u64)>,
    /// Last-use tick → key, so the least recently used entry is the first one.
    order: BTreeMap<u64, Arc<str>>,
}

impl LruCache {
    pub(super) fn new(capacity: usize) -> Self {
        Self {
            capacity,
            tick: 0,
            map: HashMap::new(),
            order: BTreeMap::new(),
        }
    }

    pub(super) fn get(&mut self, key: &str) -> Option<Arc<[f32]>> {
        let (k, entry) = self.map.get_key_value(key)?;
        let k = k.clone();
        let old = entry.1;
        self.tick += 1;
        let tick = self.tick;
        self.order.remove(&old);
        self.order.insert(tick, k.clone());
        let entry = self.map.get_mut(&*k)?;
        entry.1 = tick;
        Some(entry.0.clone())
    }

    pub(super) fn put(&mut self, key: &str, value: Arc<[f32]>) {
        if self.capacity == 0 {
            return;
        }
        self.tick += 1;
        let tick = self.tick;
        let key: Arc<str> = Arc::from(key);
        if let Some((_, old)) = self.map.insert(key.clone(), (value, tick)) {
            self.order.remove(&old);
        }
        self.order.insert(tick, key);
        while self.map.len() > self.capacity {
            let Some((_, oldest)) = self.order.pop_first() else {
                break;
            };
            self.map.remove(&*oldest);
        }
    }

    pub(super) fn len(&self) -> usize {
        self.map.len()
    }

    pub(super) fn clear(&mut self) {
        self.map.clear();
        self.order.clear();
    }

    /// Whether `key` is cached, without counting as a use (so tests can look at eviction).
    #[cfg(test)]
    pub(super) fn contains(&self, key: &str) -> bool {
        self.map.contains_key(key)
    }
}
