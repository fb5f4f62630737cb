//! The server's tile source: the stored payloads and the decoded tiles
//! (biquadratic cores and model-ladder tiles, [`TileKind`]), each in its
//! byte-bounded cache, and single-flight loading: however many requests want
//! an uncached tile at once, it is read and decoded once.
//! Every relit response (`/relight`, relit tiles) reads its tiles here, and
//! the raw-tile route shares the cache of stored payloads.
//!
//! A request first *claims* its tiles ([`claim`]): cached cores are taken,
//! tiles no one is loading are led by this request (registered as in flight),
//! tiles another request is loading are waited for — without holding a CPU
//! slot. A request that leads some tiles never waits for others' flights (two
//! such requests could wait for each other): it decodes those too, so a
//! decode is shared by every request that finds it in flight, and duplicated
//! only between two multi-tile requests that overlap while both cold. The
//! leader decodes in its one CPU task ([`Claimed::decode`]), then publishes
//! the cores to the cache and to the waiting requests. A leader that fails or
//! is dropped (its client went away) publishes nothing; its followers then
//! load the tile themselves. From a local file the payloads of the led tiles
//! are read in that same CPU task (a positional read, from the page cache as
//! a rule): a cold tile then costs one hand-over to a CPU thread instead of
//! two (a blocking read, then the CPU task), which the serving profile of
//! issue 15 found to be most of a cold tile's time beyond decode, relight and
//! encode on a loaded machine. From an object store they are fetched before
//! (one ranged GET each), so no CPU slot waits on the network. A tile is
//! decoded into a spare core buffer when one is ready (`relit::SparePlanes`,
//! pages already mapped), else into new memory.

use std::collections::HashMap;
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::{Arc, Mutex, OnceLock};

use bytes::Bytes;
use tokio::sync::watch;

use super::caching::etag_of;
use super::error::ApiError;
use super::{AppState, Decoded, DecodedKey, OpenArchive, TileKey};
use crate::archive::{ArchiveError, ArchiveIndex, RangeRead};
use crate::codec::tile::GroupSet;
use crate::relit::ladder::PlacedTile;
use crate::relit::{decode_core_into, RelitError, TileCore};

/// A tile payload as stored (or with some groups dropped), its ETag computed
/// when a response first needs it (relighting never does).
pub struct StoredTile {
    pub bytes: Bytes,
    etag: OnceLock<String>,
}

impl StoredTile {
    pub fn new(bytes: Bytes) -> StoredTile {
        StoredTile {
            bytes,
            etag: OnceLock::new(),
        }
    }

    pub fn etag(&self) -> &str {
        self.etag.get_or_init(|| etag_of(&self.bytes))
    }
}

type Flight = watch::Receiver<Option<Decoded>>;

/// A kind of decoded tile the source loads and the decoded cache keeps: a
/// biquadratic texture's cores ([`TileCore`]) or a model-ladder texture's
/// tiles ([`PlacedTile`]). [`claim`] and [`Claimed::decode`] are the same for
/// both: cache, single flight, the read in the CPU task.
pub trait TileKind: Send + Sync + Sized + 'static {
    /// This kind's tile in a cache or flight entry (None: the other kind).
    fn of(entry: &Decoded) -> Option<Arc<Self>>;
    /// The entry holding a tile of this kind.
    fn entry(tile: Arc<Self>) -> Decoded;
    /// Decodes the stored payload of tile (level, x, y).
    fn decode(
        state: &AppState,
        index: &ArchiveIndex,
        payload: &[u8],
        at: (u32, u32, u32),
    ) -> Result<Self, RelitError>;
    /// Bytes held (for the cache's budget).
    fn bytes(&self) -> usize;
}

impl TileKind for TileCore {
    fn of(entry: &Decoded) -> Option<Arc<Self>> {
        match entry {
            Decoded::Core(core) => Some(core.clone()),
            Decoded::Ladder(_) => None,
        }
    }
    fn entry(tile: Arc<Self>) -> Decoded {
        Decoded::Core(tile)
    }
    /// Into a spare core buffer when one is ready (pages already mapped).
    fn decode(
        state: &AppState,
        index: &ArchiveIndex,
        payload: &[u8],
        at: (u32, u32, u32),
    ) -> Result<Self, RelitError> {
        Ok(decode_core_into(index, payload, at, |shape| {
            state.caches.spares.take(shape)
        })?)
    }
    fn bytes(&self) -> usize {
        TileCore::bytes(self)
    }
}

impl TileKind for PlacedTile {
    fn of(entry: &Decoded) -> Option<Arc<Self>> {
        match entry {
            Decoded::Ladder(tile) => Some(tile.clone()),
            Decoded::Core(_) => None,
        }
    }
    fn entry(tile: Arc<Self>) -> Decoded {
        Decoded::Ladder(tile)
    }
    fn decode(
        _: &AppState,
        index: &ArchiveIndex,
        payload: &[u8],
        (level, x, y): (u32, u32, u32),
    ) -> Result<Self, RelitError> {
        let tile = crate::archive::decode_ladder_payload(index, payload, level, x, y)?;
        Ok(crate::relit::ladder::place(index, level, x, y, tile)?)
    }
    fn bytes(&self) -> usize {
        self.tile.codes.len() * 2
    }
}

/// Tiles being decoded now, and how many decodes there have been.
#[derive(Default)]
pub struct Loading {
    flights: Mutex<HashMap<DecodedKey, Flight>>,
    decodes: AtomicU64,
}

impl Loading {
    fn lock(&self) -> std::sync::MutexGuard<'_, HashMap<DecodedKey, Flight>> {
        self.flights.lock().unwrap_or_else(|p| p.into_inner())
    }

    /// Tile decodes since start (a metric; the single-flight test counts them).
    pub fn decodes(&self) -> u64 {
        self.decodes.load(Ordering::Relaxed)
    }

    /// Tiles in flight now.
    pub fn in_flight(&self) -> usize {
        self.lock().len()
    }
}

fn stored_key(open: &OpenArchive, level: u32, x: u32, y: u32) -> TileKey {
    TileKey {
        texture: open.texture,
        level,
        x,
        y,
        groups: GroupSet::ALL,
    }
}

fn stored_range(
    open: &OpenArchive,
    level: u32,
    x: u32,
    y: u32,
) -> Result<std::ops::Range<u64>, ArchiveError> {
    open.index
        .tile_range(level, x, y)?
        .ok_or(ArchiveError::NoSuchTile { level, x, y })
}

fn keep_stored(state: &AppState, key: TileKey, bytes: Bytes) -> Arc<StoredTile> {
    let tile = Arc::new(StoredTile::new(bytes));
    state
        .caches
        .tiles
        .insert(key, tile.clone(), tile.bytes.len() as u64 + 128);
    tile
}

/// The stored payload of tile (level, x, y) with every group: from the
/// cache, else one ranged read of the blob.
pub async fn stored(
    state: &AppState,
    open: &OpenArchive,
    level: u32,
    x: u32,
    y: u32,
) -> Result<Arc<StoredTile>, ApiError> {
    let key = stored_key(open, level, x, y);
    if let Some(tile) = state.caches.tiles.get(&key) {
        return Ok(tile);
    }
    let range = stored_range(open, level, x, y)?;
    let bytes = open.source.read_range_async(range).await?;
    Ok(keep_stored(state, key, bytes))
}

/// As [`stored`], synchronously on the calling (CPU) thread: for a local
/// file only (an object store would hold the thread for a network read).
fn stored_here(
    state: &AppState,
    open: &OpenArchive,
    level: u32,
    x: u32,
    y: u32,
) -> Result<Arc<StoredTile>, ArchiveError> {
    let key = stored_key(open, level, x, y);
    if let Some(tile) = state.caches.tiles.get(&key) {
        return Ok(tile);
    }
    let range = stored_range(open, level, x, y)?;
    let bytes = open.source.read_range(range)?;
    Ok(keep_stored(state, key, bytes.into()))
}

/// One tile this request decodes. Dropped unpublished (an error, a cancelled
/// request), it leaves the flight map, and its followers load the tile themselves.
pub struct Lead {
    state: Arc<AppState>,
    key: DecodedKey,
    /// Set when the tile is registered as in flight by this request.
    publish: Option<watch::Sender<Option<Decoded>>>,
    payload: Option<Arc<StoredTile>>,
}

impl Drop for Lead {
    fn drop(&mut self) {
        if self.publish.is_some() {
            self.state.caches.loading.lock().remove(&self.key);
        }
    }
}

/// The tiles of one request: the decoded ones at hand and the ones it decodes.
pub struct Claimed<T: TileKind = TileCore> {
    pub ready: Vec<Arc<T>>,
    leads: Vec<Lead>,
    /// The archive the leads' payloads not fetched yet are read from.
    open: Arc<OpenArchive>,
}

/// Claims tiles `tiles` of `level` (see the module documentation); the
/// payloads of the tiles this request leads are fetched before it returns
/// when they come from an object store, else read by [`Claimed::decode`].
pub async fn claim<T: TileKind>(
    state: &Arc<AppState>,
    open: &Arc<OpenArchive>,
    level: u32,
    tiles: &[(u32, u32)],
) -> Result<Claimed<T>, ApiError> {
    let key = |(x, y): (u32, u32)| DecodedKey {
        texture: open.texture,
        level,
        x,
        y,
    };
    let loading = &state.caches.loading;
    let (mut ready, mut leads) = (Vec::new(), Vec::new());
    let mut pending = tiles.to_vec();
    // A second round for the tiles whose leader published nothing: this
    // request leads them (registered unless someone else already is).
    for round in 0..2 {
        let mut follows = Vec::new();
        {
            let mut flights = loading.lock();
            for &tile in &pending {
                let key = key(tile);
                if let Some(tile) = state.caches.decoded.get(&key).as_ref().and_then(T::of) {
                    ready.push(tile);
                    continue;
                }
                let publish = match flights.get(&key) {
                    Some(flight) if round == 0 => {
                        follows.push((tile, flight.clone()));
                        continue;
                    }
                    Some(_) => None,
                    None => {
                        let (tx, rx) = watch::channel(None);
                        flights.insert(key, rx);
                        Some(tx)
                    }
                };
                leads.push(Lead {
                    state: state.clone(),
                    key,
                    publish,
                    payload: None,
                });
            }
        }
        if !leads.is_empty() {
            for (tile, _) in follows.drain(..) {
                leads.push(Lead {
                    state: state.clone(),
                    key: key(tile),
                    publish: None,
                    payload: None,
                });
            }
        }
        pending.clear();
        for (tile, mut flight) in follows {
            match flight.wait_for(|entry| entry.is_some()).await {
                Ok(entry) => match entry.as_ref().and_then(T::of) {
                    Some(tile) => ready.push(tile),
                    None => pending.push(tile),
                },
                Err(_) => pending.push(tile),
            }
        }
        if pending.is_empty() {
            break;
        }
    }
    if !open.source.is_local() {
        let payloads = futures::future::try_join_all(
            leads
                .iter()
                .map(|lead| stored(state, open, level, lead.key.x, lead.key.y)),
        )
        .await?;
        for (lead, payload) in leads.iter_mut().zip(payloads) {
            lead.payload = Some(payload);
        }
    }
    Ok(Claimed {
        ready,
        leads,
        open: open.clone(),
    })
}

impl<T: TileKind> Claimed<T> {
    /// Whether this request decodes any tile (and so may have used a spare
    /// core buffer, [`crate::relit::SparePlanes`]).
    pub fn decodes(&self) -> bool {
        !self.leads.is_empty()
    }

    /// Decodes the led tiles (in parallel when there are several), puts them
    /// in the cache, publishes them to the requests waiting for them, and
    /// returns every tile of the request (in no particular order: each
    /// knows where it lies). Runs on a CPU thread.
    pub fn decode(self, index: &ArchiveIndex) -> Result<Vec<Arc<T>>, RelitError> {
        use rayon::prelude::*;
        let Claimed {
            mut ready,
            leads,
            open,
        } = self;
        let decode_one = |lead: Lead| -> Result<Arc<T>, RelitError> {
            let (level, x, y) = (lead.key.level, lead.key.x, lead.key.y);
            let payload = match &lead.payload {
                Some(payload) => payload.clone(),
                None => stored_here(&lead.state, &open, level, x, y)?,
            };
            let tile = Arc::new(T::decode(&lead.state, index, &payload.bytes, (level, x, y))?);
            let caches = &lead.state.caches;
            caches.loading.decodes.fetch_add(1, Ordering::Relaxed);
            // Cache first, then publish: a request arriving in between finds
            // the flight already answered, one arriving after finds the cache.
            caches
                .decoded
                .insert(lead.key, T::entry(tile.clone()), tile.bytes() as u64 + 256);
            if let Some(publish) = &lead.publish {
                publish.send_replace(Some(T::entry(tile.clone())));
            }
            Ok(tile)
        };
        let decoded: Vec<Arc<T>> = if leads.len() > 1 {
            leads.into_par_iter().map(decode_one).collect::<Result<_, _>>()?
        } else {
            leads.into_iter().map(decode_one).collect::<Result<_, _>>()?
        };
        ready.extend(decoded);
        Ok(ready)
    }
}
