//! The scale-out scenario (issue 7): two API replicas (`relume serve
//! --no-worker`) and two workers (`relume worker`), all child processes on one
//! PostgreSQL database and one S3 bucket.
//!
//! An upload through replica A is claimed by a worker, which is SIGKILLed in
//! the middle of its fit; after the stale timeout the other worker fits the
//! job (attempt 2). Replica B then serves the manifest, tiles and relit images
//! byte for byte as A does, with the same ETags; there is one texture, one job,
//! and in the bucket only the archive of the attempt that won. At the end every
//! surviving process stops cleanly on SIGTERM.
//!
//! Needs PostgreSQL and an S3 endpoint (see `relume::store::testing`);
//! without them it prints `SKIPPED: …`.

use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

use relume::store::testing::{skip, PgTestDb, S3TestBucket};
use relume::store::{JobState, MetaStore, SqlMetaStore};

/// Children killed (SIGKILL) when the test ends early; their logs printed on failure.
struct Procs {
    children: Vec<(String, Child, PathBuf)>,
}

impl Procs {
    fn by_pid(&self, pid: u32) -> Option<String> {
        self.children
            .iter()
            .find(|c| c.1.id() == pid)
            .map(|c| c.0.clone())
    }

    fn kill(&mut self, name: &str) {
        let child = &mut self.children.iter_mut().find(|c| c.0 == name).unwrap().1;
        child.kill().unwrap();
        child.wait().unwrap();
    }

    /// SIGTERM, then the exit status.
    fn terminate(&mut self, name: &str) -> std::process::ExitStatus {
        let child = &mut self.children.iter_mut().find(|c| c.0 == name).unwrap().1;
        let sent = Command::new("kill")
            .args(["-TERM", &child.id().to_string()])
            .status()
            .unwrap();
        assert!(sent.success());
        let deadline = Instant::now() + Duration::from_secs(20);
        loop {
            if let Some(status) = child.try_wait().unwrap() {
                return status;
            }
            assert!(Instant::now() < deadline, "{name} did not stop on SIGTERM");
            std::thread::sleep(Duration::from_millis(50));
        }
    }
}

impl Drop for Procs {
    fn drop(&mut self) {
        for (name, child, log) in &mut self.children {
            if child.try_wait().ok().flatten().is_none() {
                let _ = child.kill();
                let _ = child.wait();
            }
            if std::thread::panicking() {
                let text = std::fs::read_to_string(&*log).unwrap_or_default();
                let tail: Vec<&str> = text.lines().rev().take(30).collect();
                eprintln!("--- {name} (last lines of its log) ---");
                for line in tail.into_iter().rev() {
                    eprintln!("{line}");
                }
            }
        }
    }
}

fn free_port() -> u16 {
    std::net::TcpListener::bind("127.0.0.1:0")
        .unwrap()
        .local_addr()
        .unwrap()
        .port()
}

/// Queue timings of every process: heartbeats every 0.3 s, stale after 3 s.
const QUEUE_ARGS: [&str; 6] = [
    "--heartbeat-secs",
    "0.3",
    "--stale-after-secs",
    "3",
    "--poll-secs",
    "0.2",
];

fn spawn(
    name: &str,
    args: &[&str],
    work: &Path,
    db: &PgTestDb,
    bucket: &S3TestBucket,
) -> (String, Child, PathBuf) {
    let data = work.join(name);
    std::fs::create_dir_all(&data).unwrap();
    let log = work.join(format!("{name}.log"));
    let mut cmd = Command::new(env!("CARGO_BIN_EXE_relume"));
    cmd.args(args)
        .arg("--data")
        .arg(&data)
        .args(["--database-url", &db.url])
        .args(["--storage-url", &bucket.url("scale")])
        .args(QUEUE_ARGS)
        .env("RUST_LOG", "info")
        .env_remove("RELUME_TOKEN")
        .stdout(Stdio::null())
        .stderr(std::fs::File::create(&log).unwrap());
    for (k, v) in bucket.env() {
        cmd.env(k, v);
    }
    (name.to_string(), cmd.spawn().unwrap(), log)
}

async fn wait_ready(client: &reqwest::Client, base: &str) {
    let deadline = Instant::now() + Duration::from_secs(30);
    loop {
        if let Ok(r) = client.get(format!("{base}/readyz")).send().await {
            if r.status() == 200 {
                return;
            }
        }
        assert!(Instant::now() < deadline, "{base} did not become ready");
        tokio::time::sleep(Duration::from_millis(100)).await;
    }
}

/// GET: (status, ETag, body).
async fn fetch(client: &reqwest::Client, url: &str) -> (u16, String, bytes::Bytes) {
    let r = client.get(url).send().await.unwrap();
    let status = r.status().as_u16();
    let etag = r
        .headers()
        .get("etag")
        .map(|v| v.to_str().unwrap().to_string())
        .unwrap_or_default();
    (status, etag, r.bytes().await.unwrap())
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn two_replicas_and_two_workers_survive_a_killed_worker() {
    let Some(db) = PgTestDb::create().await else {
        return;
    };
    let Some(bucket) = S3TestBucket::create().await else {
        return;
    };
    if cfg!(not(unix)) {
        skip("the scale-out scenario sends Unix signals");
        return;
    }
    let work = tempfile::tempdir().unwrap();

    // A capture whose fit takes a couple of seconds (2048², 40 lights).
    let capture_dir = work.path().join("capture");
    let synth = tokio::task::spawn_blocking(move || {
        std::fs::create_dir_all(&capture_dir).unwrap();
        let opts = relume::synth::SynthOptions {
            scene: relume::synth::Scene::Bumps,
            size: 2048,
            lights: None,
            held: 0,
            ambient: false,
            seed: 7,
            format: relume::synth::ImageFormat::Jpeg { quality: 90 },
        };
        let out = relume::synth::write_capture(&opts, &capture_dir.join("capture.zip")).unwrap();
        std::fs::read(out.capture).unwrap()
    });

    let (port_a, port_b) = (free_port(), free_port());
    let bind_a = format!("127.0.0.1:{port_a}");
    let bind_b = format!("127.0.0.1:{port_b}");
    // The replicas first, so that they run the migrations.
    let mut procs = Procs {
        children: vec![
            spawn(
                "replica-a",
                &["serve", "--no-worker", "--bind", &bind_a],
                work.path(),
                &db,
                &bucket,
            ),
            spawn(
                "replica-b",
                &["serve", "--no-worker", "--bind", &bind_b],
                work.path(),
                &db,
                &bucket,
            ),
        ],
    };
    let client = reqwest::Client::new();
    let (a, b) = (format!("http://{bind_a}"), format!("http://{bind_b}"));
    wait_ready(&client, &a).await;
    wait_ready(&client, &b).await;
    procs
        .children
        .push(spawn("worker-1", &["worker"], work.path(), &db, &bucket));
    procs
        .children
        .push(spawn("worker-2", &["worker"], work.path(), &db, &bucket));
    let zip = synth.await.unwrap();

    let up = client
        .post(format!("{a}/v1/textures?name=scale"))
        .body(zip)
        .send()
        .await
        .unwrap();
    assert_eq!(up.status(), 202);
    let ids: serde_json::Value = up.json().await.unwrap();
    let job_id: uuid::Uuid = ids["job_id"].as_str().unwrap().parse().unwrap();
    let tid = ids["texture_id"].as_str().unwrap().to_string();

    // Watch the queue row: once a worker is fitting, SIGKILL that worker.
    let meta = SqlMetaStore::connect(&db.url, 1).await.unwrap();
    let deadline = Instant::now() + Duration::from_secs(60);
    let (victim, first) = loop {
        let job = meta.job(job_id).await.unwrap().unwrap();
        assert_ne!(
            job.state,
            JobState::Succeeded,
            "the fit ended before it could be interrupted"
        );
        // In the pipeline (decode, fit, pyramid, write), not still fetching the capture.
        if job.state == JobState::Running && job.progress > 0.0 && job.stage != "starting" {
            // Worker ids are "<pid>-<process uuid>-w<n>".
            let claimed = job.claimed_by.clone().unwrap();
            let pid: u32 = claimed.split('-').next().unwrap().parse().unwrap();
            break (procs.by_pid(pid).expect("claimed by one of our workers"), job);
        }
        assert!(Instant::now() < deadline, "no worker started the fit: {job:?}");
        tokio::time::sleep(Duration::from_millis(20)).await;
    };
    assert_eq!(first.attempts, 1);
    procs.kill(&victim);
    let survivor = if victim == "worker-1" {
        "worker-2"
    } else {
        "worker-1"
    };

    // The other worker takes the job over once its heartbeat is stale.
    let deadline = Instant::now() + Duration::from_secs(60);
    let job = loop {
        let (status, _, body) = fetch(&client, &format!("{b}/v1/jobs/{job_id}")).await;
        assert_eq!(status, 200);
        let job: serde_json::Value = serde_json::from_slice(&body).unwrap();
        if job["state"] == "succeeded" || job["state"] == "failed" {
            break job;
        }
        assert!(
            Instant::now() < deadline,
            "the job was not finished by {survivor}: {job}"
        );
        tokio::time::sleep(Duration::from_millis(100)).await;
    };
    assert_eq!(
        (job["state"].as_str(), job["attempts"].as_u64()),
        (Some("succeeded"), Some(2)),
        "{job}"
    );
    let row = meta.job(job_id).await.unwrap().unwrap();
    assert_eq!(row.claimed_by, None);
    let texture = meta.texture(tid.parse().unwrap()).await.unwrap().unwrap();
    let archive = texture.archive_key.clone().unwrap();
    assert_eq!(archive, format!("textures/{tid}/{job_id}-2.pmtiles"));

    // Replica B serves what replica A serves: manifest, every tile of the
    // three coarsest levels, relit images and tiles, with the same ETags.
    let (sa, _, manifest_a) = fetch(&client, &format!("{a}/v1/textures/{tid}")).await;
    let (sb, _, manifest_b) = fetch(&client, &format!("{b}/v1/textures/{tid}")).await;
    assert_eq!((sa, sb), (200, 200));
    assert_eq!(manifest_a, manifest_b);
    let manifest: serde_json::Value = serde_json::from_slice(&manifest_a).unwrap();
    assert_eq!(
        (manifest["width"].as_u64(), manifest["height"].as_u64()),
        (Some(2048), Some(2048))
    );
    let levels = manifest["levels"].as_array().unwrap();
    let mut urls = Vec::new();
    for (l, level) in levels.iter().enumerate().rev().take(3) {
        for y in 0..level["tiles_y"].as_u64().unwrap() {
            for x in 0..level["tiles_x"].as_u64().unwrap() {
                urls.push(format!("/v1/textures/{tid}/tiles/{l}/{x}/{y}"));
            }
        }
    }
    urls.push(format!("/v1/textures/{tid}/tiles/0/3/5"));
    urls.push(format!(
        "/v1/textures/{tid}/tiles/0/1/1/relit.jpg?light=0.3,0.2,0.9"
    ));
    urls.push(format!("/v1/textures/{tid}/tiles/2/0/0/relit.png?light=135:40"));
    urls.push(format!(
        "/v1/textures/{tid}/relight?light=-0.4,0.1,0.8&width=256&format=png"
    ));
    urls.push(format!(
        "/v1/textures/{tid}/relight?light=0,0,1&region=512,512,256,256&format=webp"
    ));
    assert!(urls.len() > 6, "{urls:?}");
    for url in &urls {
        let from_a = fetch(&client, &format!("{a}{url}")).await;
        let from_b = fetch(&client, &format!("{b}{url}")).await;
        assert_eq!(from_a.0, 200, "{url}: {}", String::from_utf8_lossy(&from_a.2));
        assert!(!from_a.1.is_empty(), "{url}: an ETag");
        assert_eq!((from_b.0, &from_b.1), (200, &from_a.1), "{url}");
        assert_eq!(from_b.2, from_a.2, "{url}: the same bytes");
        let revalidated = client
            .get(format!("{b}{url}"))
            .header("if-none-match", &from_a.1)
            .send()
            .await
            .unwrap();
        assert_eq!(revalidated.status(), 304, "{url}");
    }

    // One texture, one job, and in the bucket only the winning attempt's archive.
    let (_, _, listed) = fetch(&client, &format!("{b}/v1/textures")).await;
    let listed: serde_json::Value = serde_json::from_slice(&listed).unwrap();
    assert_eq!(listed["textures"].as_array().unwrap().len(), 1, "{listed}");
    let (_, _, jobs) = fetch(&client, &format!("{a}/v1/jobs")).await;
    let jobs: serde_json::Value = serde_json::from_slice(&jobs).unwrap();
    assert_eq!(jobs["jobs"].as_array().unwrap().len(), 1, "{jobs}");
    assert_eq!(bucket.keys().await, vec![format!("scale/{archive}")]);
    meta.close().await;

    // Graceful stops: the surviving worker and both replicas exit 0 on SIGTERM.
    for name in [survivor, "replica-a", "replica-b"] {
        let status = procs.terminate(name);
        assert!(status.success(), "{name} exited with {status}");
    }
}
