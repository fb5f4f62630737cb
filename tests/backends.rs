//! The HTTP contract on the shared backends (issue 7): PostgreSQL for metadata
//! and the queue, an S3-compatible store for blobs. Each test makes its own
//! database (`relume_test_<uuid>`, dropped afterwards) or bucket; without a
//! server it prints `SKIPPED: …` (see `relume::store::testing`), and with
//! `RELUME_TEST_POSTGRES` / `RELUME_TEST_S3_ENDPOINT` set (as `.ci/run` does) a
//! missing server is a failure.
//!
//! What is served from PostgreSQL (and S3) is compared byte for byte with what
//! the embedded default (SQLite + a folder) serves for the same upload.

mod common;

use axum::http::StatusCode;
use common::{capture_zip, TestServer};
use relume::store::testing::{PgTestDb, S3TestBucket};

/// What a fitted texture serves: manifest levels, a tile with its ETag, a relit PNG.
#[derive(Debug, PartialEq)]
struct Served {
    levels: serde_json::Value,
    tile: bytes::Bytes,
    tile_etag: String,
    relit: bytes::Bytes,
    relit_etag: String,
}

/// Uploads `zip`, waits for its fit, and reads what the texture serves.
async fn upload_and_read(s: &TestServer, zip: Vec<u8>) -> Served {
    let up = s.upload("?name=shared", zip).await;
    assert_eq!(up.status, StatusCode::ACCEPTED, "{}", up.text());
    let ids = up.json();
    let job = s.wait_job(ids["job_id"].as_str().unwrap()).await;
    assert_eq!(job["state"], "succeeded", "{job}");
    assert_eq!(job["attempts"], 1, "{job}");
    let tid = ids["texture_id"].as_str().unwrap();
    let manifest = s.get(&format!("/v1/textures/{tid}")).await;
    assert_eq!(manifest.status, StatusCode::OK, "{}", manifest.text());
    assert_eq!(manifest.json()["state"], "ready");
    let tile = s.get(&format!("/v1/textures/{tid}/tiles/0/0/0")).await;
    assert_eq!(tile.status, StatusCode::OK, "{}", tile.text());
    let relit = s
        .get(&format!(
            "/v1/textures/{tid}/relight?light=0.3,0.2,0.9&format=png"
        ))
        .await;
    assert_eq!(relit.status, StatusCode::OK, "{}", relit.text());
    Served {
        levels: manifest.json()["levels"].clone(),
        tile_etag: tile.headers["etag"].to_str().unwrap().to_string(),
        tile: tile.body,
        relit_etag: relit.headers["etag"].to_str().unwrap().to_string(),
        relit: relit.body,
    }
}

/// The same upload on the embedded default.
async fn reference(zip: Vec<u8>) -> Served {
    let s = TestServer::start(|_| {}).await;
    let served = upload_and_read(&s, zip).await;
    s.stop().await;
    served
}

fn capture() -> Vec<u8> {
    capture_zip(48, 40, 10)
}

#[tokio::test]
async fn postgres_serves_the_same_texture_as_sqlite() {
    let Some(db) = PgTestDb::create().await else {
        return;
    };
    let s = TestServer::start(|c| c.database_url = Some(db.url.clone())).await;
    let ready = s.get("/readyz").await;
    assert_eq!(
        (ready.status, ready.json()["database"].as_str()),
        (StatusCode::OK, Some("postgres"))
    );
    let served = upload_and_read(&s, capture()).await;
    let metrics = s.get("/metrics").await.text();
    assert!(
        metrics.contains("relume_jobs{state=\"succeeded\"} 1"),
        "{metrics}"
    );
    s.stop().await;
    assert_eq!(served, reference(capture()).await);
}

#[tokio::test]
async fn postgres_restart_keeps_every_texture_and_dedupes() {
    let Some(db) = PgTestDb::create().await else {
        return;
    };
    let url = db.url.clone();
    let s = TestServer::start(|c| {
        c.no_worker = true;
        c.database_url = Some(url.clone());
    })
    .await;
    let a = s.upload("?name=a", capture_zip(4, 4, 6)).await.json();
    let b = s.upload("?name=b", capture_zip(4, 4, 7)).await.json();
    let again = s.upload("?name=a2", capture_zip(4, 4, 6)).await;
    assert_eq!((again.status, again.json()), (StatusCode::OK, a.clone()));
    let dir = s.stop().await;

    let s = TestServer::start_in(dir, |c| {
        c.no_worker = true;
        c.database_url = Some(url.clone());
    })
    .await;
    let listed = s.get("/v1/textures").await.json();
    let ids: Vec<&str> = listed["textures"]
        .as_array()
        .unwrap()
        .iter()
        .map(|t| t["id"].as_str().unwrap())
        .collect();
    assert_eq!(
        ids,
        vec![
            b["texture_id"].as_str().unwrap(),
            a["texture_id"].as_str().unwrap()
        ]
    );
    let job = s
        .get(&format!("/v1/jobs/{}", a["job_id"].as_str().unwrap()))
        .await
        .json();
    assert_eq!(
        (job["state"].as_str(), job["attempts"].as_u64()),
        (Some("queued"), Some(0))
    );
    let queued = s.get("/v1/jobs?state=queued").await.json();
    assert_eq!(queued["jobs"].as_array().unwrap().len(), 2);
    let again = s.upload("?name=a", capture_zip(4, 4, 6)).await;
    assert_eq!((again.status, again.json()), (StatusCode::OK, a));
    s.stop().await;
}

#[tokio::test]
async fn postgres_and_s3_serve_the_same_texture_as_the_embedded_default() {
    let Some(db) = PgTestDb::create().await else {
        return;
    };
    let Some(bucket) = S3TestBucket::create().await else {
        return;
    };
    let s = TestServer::start(|c| {
        c.database_url = Some(db.url.clone());
        c.storage_url = Some(bucket.url("replicas/one"));
        c.storage_options = bucket.options();
    })
    .await;
    let served = upload_and_read(&s, capture()).await;
    let tid = s.get("/v1/textures").await.json()["textures"][0]["id"]
        .as_str()
        .unwrap()
        .to_string();
    let keys = bucket.keys().await;
    // Only the committed archive: the capture went with the finished job, and
    // nothing temporary is left.
    assert_eq!(keys.len(), 1, "{keys:?}");
    assert!(
        keys[0].starts_with(&format!("replicas/one/textures/{tid}/")) && keys[0].ends_with("-1.pmtiles"),
        "{keys:?}"
    );
    // A second process on the same database and bucket serves the same bytes.
    let other = TestServer::start(|c| {
        c.no_worker = true;
        c.database_url = Some(db.url.clone());
        c.storage_url = Some(bucket.url("replicas/one"));
        c.storage_options = bucket.options();
    })
    .await;
    let tile = other.get(&format!("/v1/textures/{tid}/tiles/0/0/0")).await;
    assert_eq!(
        (tile.status, tile.headers["etag"].to_str().unwrap()),
        (StatusCode::OK, served.tile_etag.as_str())
    );
    assert_eq!(tile.body, served.tile);
    // Deleting removes the rows and the archive in the bucket.
    let r = other
        .call(
            axum::http::Request::delete(format!("/v1/textures/{tid}"))
                .body(axum::body::Body::empty())
                .unwrap(),
        )
        .await;
    assert_eq!(r.status, StatusCode::NO_CONTENT);
    assert!(bucket.keys().await.is_empty());
    other.stop().await;
    s.stop().await;
    assert_eq!(served, reference(capture()).await);
}

#[tokio::test]
async fn an_api_only_server_and_a_separate_worker_share_the_postgres_queue() {
    let Some(db) = PgTestDb::create().await else {
        return;
    };
    let api = TestServer::start(|c| {
        c.no_worker = true;
        c.database_url = Some(db.url.clone());
    })
    .await;
    // The worker: its own data folder (spool), the API's blob folder.
    let work_dir = tempfile::tempdir().unwrap();
    let mut wc = common::config(work_dir.path());
    wc.database_url = Some(db.url.clone());
    wc.storage_url = Some(format!("file://{}", api.dir.path().display()));
    wc.queue.poll = std::time::Duration::from_millis(50);
    let (stop_tx, stop_rx) = tokio::sync::oneshot::channel::<()>();
    let worker = tokio::spawn(relume::jobs::work_until(wc.jobs(), async {
        let _ = stop_rx.await;
    }));
    let up = api.upload("?name=split", capture_zip(24, 16, 8)).await;
    assert_eq!(up.status, StatusCode::ACCEPTED);
    let job = api.wait_job(up.json()["job_id"].as_str().unwrap()).await;
    assert_eq!(
        (job["state"].as_str(), job["attempts"].as_u64()),
        (Some("succeeded"), Some(1))
    );
    let tid = up.json()["texture_id"].as_str().unwrap().to_string();
    assert_eq!(
        api.get(&format!("/v1/textures/{tid}/tiles/0/0/0")).await.status,
        StatusCode::OK
    );
    stop_tx.send(()).unwrap();
    worker.await.unwrap().unwrap();
    api.stop().await;
}
