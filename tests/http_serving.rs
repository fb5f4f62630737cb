//! The serving path's contracts that need a fitted texture (issue 15):
//! single-flight tile loading (N concurrent cold requests for one tile decode
//! it once), the byte bounds of the tile caches under a scan of every tile,
//! and one read of a cold tile's payload, shared with the raw-tile route.

mod common;

use axum::body::Body;
use axum::http::{Request, StatusCode};
use common::{capture_files, zip_of, TestServer};
use relume::http::AppState;

/// Uploads a 96×64 capture in 32-texel tiles and waits for its fit.
async fn fitted(s: &TestServer) -> String {
    let up = s.upload("?tile=32", zip_of(&capture_files(96, 64, 8))).await;
    assert_eq!(up.status, StatusCode::ACCEPTED, "{}", up.text());
    let ids = up.json();
    let job = s.wait_job(ids["job_id"].as_str().unwrap()).await;
    assert_eq!(job["state"], "succeeded", "{job}");
    ids["texture_id"].as_str().unwrap().to_string()
}

fn state(s: &TestServer) -> &AppState {
    &s.server.as_ref().unwrap().state
}

/// GETs every URI at once (each on its own task); returns the statuses.
async fn all_at_once(s: &TestServer, uris: Vec<String>) -> Vec<StatusCode> {
    let tasks: Vec<_> = uris
        .into_iter()
        .map(|uri| {
            let router = s.router.clone();
            tokio::spawn(async move {
                common::call(&router, Request::get(uri).body(Body::empty()).unwrap())
                    .await
                    .status
            })
        })
        .collect();
    let mut statuses = Vec::new();
    for t in tasks {
        statuses.push(t.await.unwrap());
    }
    statuses
}

#[tokio::test(flavor = "multi_thread", worker_threads = 4)]
async fn concurrent_cold_requests_decode_each_tile_once() {
    let s = TestServer::start(|_| {}).await;
    let tid = fitted(&s).await;
    let loading = &state(&s).caches.loading;
    let before = loading.decodes();

    // 16 relit tiles of one cold tile, each with its own light (no relit-cache hit).
    let uris = (0..16)
        .map(|i| format!("/v1/textures/{tid}/tiles/0/1/1/relit.jpg?light={}:45", i * 20))
        .collect();
    let statuses = all_at_once(&s, uris).await;
    assert!(statuses.iter().all(|&c| c == StatusCode::OK), "{statuses:?}");
    assert_eq!(loading.decodes() - before, 1, "one tile, decoded once");

    // 12 previews of a cold region over four level-0 tiles, 12 lights: each of
    // the four tiles decoded once (tiles (0,0), (1,0), (0,1) and (1,1) were
    // not loaded yet except (1,1)).
    let before = loading.decodes();
    let uris = (0..12)
        .map(|i| {
            format!(
                "/v1/textures/{tid}/relight?light={}:30&region=0,0,64,64&format=png",
                i * 25
            )
        })
        .collect();
    let statuses = all_at_once(&s, uris).await;
    assert!(statuses.iter().all(|&c| c == StatusCode::OK), "{statuses:?}");
    assert_eq!(
        loading.decodes() - before,
        3,
        "three cold tiles, each decoded once"
    );
    assert_eq!(loading.in_flight(), 0);
    s.stop().await;
}

#[tokio::test]
async fn tile_caches_stay_within_their_budgets_over_a_scan_of_every_tile() {
    // Room for about three decoded 8-bit cores (32² × 9 bytes + overhead), a
    // few stored payloads, and two spare cores.
    let (decoded_budget, tile_budget, spare_budget) = (30_000u64, 12_000u64, 2 * 9 * 32 * 32);
    let s = TestServer::start(|c| {
        c.cache.decoded_bytes = decoded_budget;
        c.cache.tile_bytes = tile_budget;
        c.cache.spare_bytes = spare_budget;
    })
    .await;
    let tid = fitted(&s).await;
    let m = s.get(&format!("/v1/textures/{tid}")).await.json();
    let caches = &state(&s).caches;
    let mut requests = 0u64;
    for (round, light) in ["0,0,1", "0.5,0.2,0.8"].iter().enumerate() {
        for level in m["levels"].as_array().unwrap() {
            let l = level["level"].as_u64().unwrap();
            for y in 0..level["tiles_y"].as_u64().unwrap() {
                for x in 0..level["tiles_x"].as_u64().unwrap() {
                    let base = format!("/v1/textures/{tid}/tiles/{l}/{x}/{y}");
                    let r = s.get(&format!("{base}/relit.png?light={light}")).await;
                    assert_eq!(r.status, StatusCode::OK, "{base}: {}", r.text());
                    if round == 0 {
                        let r = s.get(&base).await;
                        assert_eq!(r.status, StatusCode::OK, "{base}: {}", r.text());
                    }
                    requests += 1;
                    let (decoded, tiles) = (caches.decoded.usage(), caches.tiles.usage());
                    assert!(
                        decoded.1 <= decoded_budget,
                        "{base}: decoded cache holds {decoded:?}"
                    );
                    assert!(tiles.1 <= tile_budget, "{base}: tile cache holds {tiles:?}");
                    let spares = caches.spares.usage();
                    assert!(
                        spares.1 <= spare_budget as usize,
                        "{base}: spare cores hold {spares:?}"
                    );
                }
            }
        }
        if round == 0 {
            // Every tile decoded once in the first scan …
            assert_eq!(caches.loading.decodes(), requests);
        }
    }
    // … and the second scan decoded again the ones the budget had evicted.
    assert!(caches.loading.decodes() > requests / 2);
    s.stop().await;
}

/// A cold relit tile reads its stored payload once, into the cache of stored
/// payloads the raw-tile route shares: from a local file inside the request's
/// CPU task, from an object store (`memory://`) fetched before it. The raw
/// tile afterwards is a cache hit with the same bytes either way.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_cold_relit_tile_reads_its_payload_once_into_the_shared_tile_cache() {
    for memory in [false, true] {
        let s = TestServer::start(|c| {
            if memory {
                c.storage_url = Some("memory://".into());
            }
        })
        .await;
        let tid = fitted(&s).await;
        let caches = &state(&s).caches;
        let (decodes, hits, misses) = (
            caches.loading.decodes(),
            caches.tiles.hits(),
            caches.tiles.misses(),
        );
        let r = s
            .get(&format!(
                "/v1/textures/{tid}/tiles/0/2/1/relit.jpg?light=0.3,0.2,0.9"
            ))
            .await;
        assert_eq!(r.status, StatusCode::OK, "memory {memory}: {}", r.text());
        assert_eq!(caches.loading.decodes() - decodes, 1, "memory {memory}");
        assert_eq!(caches.tiles.usage().0, 1, "memory {memory}: the payload is kept");
        assert_eq!(caches.tiles.misses() - misses, 1, "memory {memory}: read once");
        let raw = s.get(&format!("/v1/textures/{tid}/tiles/0/2/1")).await;
        assert_eq!(raw.status, StatusCode::OK, "memory {memory}");
        assert_eq!(
            caches.tiles.hits() - hits,
            1,
            "memory {memory}: the raw tile is a hit"
        );
        assert_eq!(caches.tiles.misses() - misses, 1, "memory {memory}");
        assert_eq!(caches.tiles.usage().0, 1, "memory {memory}");
        assert!(!raw.body.is_empty(), "memory {memory}");
        s.stop().await;
    }
}

/// A tile decoded for the first time goes into a spare core buffer made
/// (touched) after an earlier decode, off the request's path; the spare then
/// belongs to the cache, and the spares stay within their budget.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_cold_tile_is_decoded_into_a_spare_made_after_an_earlier_decode() {
    let s = TestServer::start(|c| c.cache.spare_bytes = 9 * 32 * 32).await;
    let tid = fitted(&s).await;
    let caches = &state(&s).caches;
    let relit = |x: u32| format!("/v1/textures/{tid}/tiles/0/{x}/0/relit.png?light=0.3,0.2,0.9");
    assert_eq!(s.get(&relit(0)).await.status, StatusCode::OK);
    // the refill runs on a blocking thread once the response is computed
    for _ in 0..1000 {
        if caches.spares.usage().0 == 1 {
            break;
        }
        tokio::time::sleep(std::time::Duration::from_millis(10)).await;
    }
    assert_eq!(
        caches.spares.usage(),
        (1, 9 * 32 * 32),
        "one spare of a 32² 8-bit core"
    );
    let taken = caches.spares.taken();
    let decodes = caches.loading.decodes();
    assert_eq!(s.get(&relit(1)).await.status, StatusCode::OK);
    assert_eq!(caches.loading.decodes() - decodes, 1);
    assert_eq!(caches.spares.taken() - taken, 1, "decoded into the spare");
    s.stop().await;
}
