//! A least-recently-used cache bounded by bytes, with hit/miss counters; the
//! server keeps four (archive indexes, compressed tiles, decoded tiles, relit
//! responses), each keyed by a plain struct (as martin does) so that keys are
//! cheap to hash and impossible to confuse.
//!
//! Entries larger than a quarter of the budget are not kept (one huge relit
//! image must not flush everything else).

use std::collections::{BTreeMap, HashMap};
use std::hash::Hash;
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::Mutex;

struct Entry<V> {
    value: V,
    bytes: u64,
    tick: u64,
}

struct Inner<K, V> {
    map: HashMap<K, Entry<V>>,
    /// Recency order: tick → key; the smallest tick is the least recently used.
    order: BTreeMap<u64, K>,
    bytes: u64,
    tick: u64,
}

/// The cache; values are cloned out (use `Arc` or `Bytes` values).
pub struct ByteLru<K, V> {
    name: &'static str,
    capacity: u64,
    inner: Mutex<Inner<K, V>>,
    hits: AtomicU64,
    misses: AtomicU64,
}

impl<K: Clone + Eq + Hash, V: Clone> ByteLru<K, V> {
    pub fn new(name: &'static str, capacity: u64) -> ByteLru<K, V> {
        ByteLru {
            name,
            capacity,
            inner: Mutex::new(Inner {
                map: HashMap::new(),
                order: BTreeMap::new(),
                bytes: 0,
                tick: 0,
            }),
            hits: AtomicU64::new(0),
            misses: AtomicU64::new(0),
        }
    }

    fn lock(&self) -> std::sync::MutexGuard<'_, Inner<K, V>> {
        self.inner.lock().unwrap_or_else(|p| p.into_inner())
    }

    pub fn get(&self, key: &K) -> Option<V> {
        let mut inner = self.lock();
        inner.tick += 1;
        let tick = inner.tick;
        let found = inner.map.get_mut(key).map(|e| {
            let old = std::mem::replace(&mut e.tick, tick);
            (old, e.value.clone())
        });
        match found {
            Some((old, value)) => {
                inner.order.remove(&old);
                inner.order.insert(tick, key.clone());
                self.hits.fetch_add(1, Ordering::Relaxed);
                Some(value)
            }
            None => {
                self.misses.fetch_add(1, Ordering::Relaxed);
                None
            }
        }
    }

    /// Inserts (or replaces) an entry of `bytes` bytes, evicting the least
    /// recently used entries to stay within the budget.
    pub fn insert(&self, key: K, value: V, bytes: u64) {
        if bytes > self.capacity / 4 {
            return;
        }
        let mut inner = self.lock();
        if let Some(old) = inner.map.remove(&key) {
            inner.order.remove(&old.tick);
            inner.bytes -= old.bytes;
        }
        while inner.bytes + bytes > self.capacity {
            let Some((_, victim)) = inner.order.pop_first() else {
                break;
            };
            if let Some(e) = inner.map.remove(&victim) {
                inner.bytes -= e.bytes;
            }
        }
        inner.tick += 1;
        let tick = inner.tick;
        inner.order.insert(tick, key.clone());
        inner.map.insert(key, Entry { value, bytes, tick });
        inner.bytes += bytes;
    }

    /// Drops every entry whose key matches (e.g. all of a deleted texture).
    pub fn remove_where(&self, mut matches: impl FnMut(&K) -> bool) {
        let mut inner = self.lock();
        let doomed: Vec<(K, u64)> = inner
            .map
            .iter()
            .filter(|(k, _)| matches(k))
            .map(|(k, e)| (k.clone(), e.tick))
            .collect();
        for (k, tick) in doomed {
            inner.order.remove(&tick);
            if let Some(e) = inner.map.remove(&k) {
                inner.bytes -= e.bytes;
            }
        }
    }

    pub fn name(&self) -> &'static str {
        self.name
    }
    pub fn capacity(&self) -> u64 {
        self.capacity
    }
    /// (entries, bytes) held now.
    pub fn usage(&self) -> (usize, u64) {
        let inner = self.lock();
        (inner.map.len(), inner.bytes)
    }
    pub fn hits(&self) -> u64 {
        self.hits.load(Ordering::Relaxed)
    }
    pub fn misses(&self) -> u64 {
        self.misses.load(Ordering::Relaxed)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn evicts_least_recently_used_by_bytes() {
        let c: ByteLru<u32, &str> = ByteLru::new("t", 100);
        c.insert(1, "a", 25);
        c.insert(2, "b", 25);
        c.insert(3, "c", 25);
        c.insert(4, "d", 25);
        assert_eq!(c.usage(), (4, 100));
        assert_eq!(c.get(&1), Some("a")); // 1 is now the most recent
        c.insert(5, "e", 25); // evicts 2, the least recent
        assert_eq!(c.get(&2), None);
        assert_eq!(
            (c.get(&1), c.get(&3), c.get(&5)),
            (Some("a"), Some("c"), Some("e"))
        );
        assert_eq!(c.usage(), (4, 100));
        assert_eq!((c.hits(), c.misses()), (4, 1));
    }

    #[test]
    fn replacing_and_oversized_entries() {
        let c: ByteLru<u32, u32> = ByteLru::new("t", 100);
        c.insert(1, 10, 20);
        c.insert(1, 11, 5);
        assert_eq!((c.get(&1), c.usage()), (Some(11), (1, 5)));
        c.insert(2, 20, 26); // more than a quarter of the budget: not kept
        assert_eq!(c.get(&2), None);
        assert_eq!(c.usage(), (1, 5));
    }

    #[test]
    fn remove_where_drops_matching_keys_and_their_bytes() {
        let c: ByteLru<(u32, u32), ()> = ByteLru::new("t", 1000);
        for t in 0..3 {
            for i in 0..4 {
                c.insert((t, i), (), 10);
            }
        }
        c.remove_where(|k| k.0 == 1);
        assert_eq!(c.usage(), (8, 80));
        assert_eq!(c.get(&(1, 0)), None);
        assert_eq!(c.get(&(2, 3)), Some(()));
        // Eviction order survives the removal.
        for i in 0..100 {
            c.insert((9, i), (), 10);
        }
        assert_eq!(c.usage(), (100, 1000));
    }
}
