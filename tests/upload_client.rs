//! Batch upload end to end (issue 8): `relume upload` against a server on a
//! real socket (a batch with skipping and one corrupt capture; `--no-normals`;
//! an upload cut off halfway, then sent again), the `hash` and job listings, and the memory
//! of a `relume serve` child process receiving a 1 GiB archive.

mod common;

use std::io::BufRead;
use std::path::Path;
use std::sync::Arc;
use std::time::Duration;

use bytes::Bytes;
use relume::http::{AppState, Server};
use serde_json::Value;

const BIN: &str = env!("CARGO_BIN_EXE_relume");

/// An in-process server on a loopback socket.
struct NetServer {
    base: String,
    state: Arc<AppState>,
    dir: tempfile::TempDir,
    stop: Option<tokio::sync::oneshot::Sender<()>>,
    running: tokio::task::JoinHandle<anyhow::Result<()>>,
}

impl NetServer {
    async fn start(tweak: impl FnOnce(&mut relume::http::ServeConfig)) -> NetServer {
        let dir = tempfile::tempdir().unwrap();
        let mut c = common::config(dir.path());
        tweak(&mut c);
        let server = Server::start(c).await.unwrap();
        let state = server.state.clone();
        let listener = tokio::net::TcpListener::bind("127.0.0.1:0").await.unwrap();
        let base = format!("http://{}", listener.local_addr().unwrap());
        let (tx, rx) = tokio::sync::oneshot::channel::<()>();
        let running = tokio::spawn(server.run(listener, async {
            let _ = rx.await;
        }));
        NetServer {
            base,
            state,
            dir,
            stop: Some(tx),
            running,
        }
    }

    async fn get(&self, path: &str) -> Value {
        let r = reqwest::get(format!("{}{path}", self.base)).await.unwrap();
        assert!(r.status().is_success(), "{path}: {}", r.status());
        r.json().await.unwrap()
    }

    async fn stop(mut self) {
        if let Some(tx) = self.stop.take() {
            let _ = tx.send(());
        }
        self.running.await.unwrap().unwrap();
    }

    /// Files directly under `<data>/<sub>` (none when it does not exist).
    fn files_in(&self, sub: &str) -> Vec<String> {
        list_files(&self.dir.path().join(sub))
    }
}

fn list_files(dir: &Path) -> Vec<String> {
    let mut out = Vec::new();
    if let Ok(rd) = std::fs::read_dir(dir) {
        for e in rd.flatten() {
            let p = e.path();
            if p.is_dir() {
                out.extend(list_files(&p));
            } else {
                out.push(p.display().to_string());
            }
        }
    }
    out.sort();
    out
}

/// A capture folder of `n` lights at `w`×`h`.
fn capture_dir(dir: &Path, w: u32, h: u32, n: usize) {
    std::fs::create_dir_all(dir).unwrap();
    for (name, bytes) in common::capture_files(w, h, n) {
        std::fs::write(dir.join(name), bytes).unwrap();
    }
}

struct Run {
    status: i32,
    stdout: String,
    stderr: String,
}

impl Run {
    fn results(&self) -> Vec<Value> {
        self.stdout
            .lines()
            .map(|l| serde_json::from_str(l).unwrap_or_else(|e| panic!("{e}: {l}\n{}", self.stderr)))
            .collect()
    }
}

async fn relume(args: &[&str]) -> Run {
    let out = tokio::process::Command::new(BIN)
        .args(args)
        .env("RUST_LOG", "warn")
        .output()
        .await
        .unwrap();
    Run {
        status: out.status.code().unwrap_or(-1),
        stdout: String::from_utf8_lossy(&out.stdout).into_owned(),
        stderr: String::from_utf8_lossy(&out.stderr).into_owned(),
    }
}

fn by_path(results: &[Value]) -> std::collections::BTreeMap<String, Value> {
    results
        .iter()
        .map(|r| (r["path"].as_str().unwrap().to_string(), r.clone()))
        .collect()
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_batch_is_fitted_then_skipped_and_a_corrupt_capture_fails_alone() {
    let s = NetServer::start(|c| c.queue.concurrency = 2).await;
    let work = tempfile::tempdir().unwrap();
    let batch = work.path().join("my captures");
    let mut expected = Vec::new();
    for i in 0..10 {
        // Different light counts: ten different archives.
        let dir = batch.join(format!("capture {i:02}"));
        capture_dir(&dir, 32, 32, 8 + i);
        expected.push(dir.display().to_string());
    }
    let batch_arg = batch.display().to_string();

    let first = relume(&[
        "upload",
        "--server",
        &s.base,
        "--jobs",
        "4",
        "--json",
        "--name-from-path",
        &batch_arg,
    ])
    .await;
    assert_eq!(first.status, 0, "{}\n{}", first.stdout, first.stderr);
    let results = by_path(&first.results());
    assert_eq!(results.keys().cloned().collect::<Vec<_>>(), expected);
    for (path, r) in &results {
        assert_eq!(r["state"], "succeeded", "{path}: {r}");
        assert_eq!(r["uploaded"], true);
        assert!(r["error"].is_null());
        let texture = r["texture_id"].as_str().unwrap();
        let manifest = s.get(&format!("/v1/textures/{texture}")).await;
        assert_eq!(
            manifest["name"],
            Path::new(path).file_name().unwrap().to_str().unwrap()
        );
        assert_eq!(r["training_rmse"], manifest["fit"]["training_rmse"]);
        assert_eq!(r["rmse_unit"], 255.0);
        assert_eq!(manifest["source_sha256"], r["sha256"]);
        // The server knows the archive by the hash the client computed.
        let sha = r["sha256"].as_str().unwrap();
        let found = s.get(&format!("/v1/textures?hash={sha}")).await;
        let ids: Vec<&str> = found["textures"]
            .as_array()
            .unwrap()
            .iter()
            .map(|t| t["id"].as_str().unwrap())
            .collect();
        assert_eq!(ids, vec![texture]);
        assert_eq!(found["textures"][0]["job_id"], r["job_id"]);
        // Not with other fit options.
        let other = s.get(&format!("/v1/textures?hash={sha}&bits=16")).await;
        assert_eq!(other["textures"], serde_json::json!([]));
    }
    let succeeded = s.get("/v1/jobs?state=succeeded&limit=500").await;
    assert_eq!(succeeded["jobs"].as_array().unwrap().len(), 10);
    assert!(s.get("/v1/jobs?state=queued").await["jobs"]
        .as_array()
        .unwrap()
        .is_empty());

    // Again: all ten are on the server already.
    let second = relume(&["upload", "--server", &s.base, "--jobs", "4", "--json", &batch_arg]).await;
    assert_eq!(second.status, 0, "{}", second.stderr);
    let again = by_path(&second.results());
    assert_eq!(again.len(), 10);
    for (path, r) in &again {
        assert_eq!(r["state"], "skipped", "{path}: {r}");
        assert_eq!(r["uploaded"], false);
        assert_eq!(r["texture_id"], results[path]["texture_id"]);
        assert_eq!(r["training_rmse"], results[path]["training_rmse"]);
    }
    assert_eq!(
        s.get("/v1/jobs?limit=500").await["jobs"]
            .as_array()
            .unwrap()
            .len(),
        10,
        "nothing new was fitted"
    );

    // A corrupt archive in the batch fails alone, with its code.
    let good = common::capture_zip(8, 8, 6);
    std::fs::write(batch.join("broken.zip"), &good[..good.len() / 2]).unwrap();
    let third = relume(&["upload", "--server", &s.base, "--jobs", "4", "--json", &batch_arg]).await;
    assert_eq!(third.status, 1, "{}", third.stderr);
    let third = by_path(&third.results());
    assert_eq!(third.len(), 11);
    let broken = &third[&batch.join("broken.zip").display().to_string()];
    assert_eq!(broken["state"], "failed");
    assert_eq!(broken["error"]["code"], "corrupt_archive", "{broken}");
    assert!(broken["texture_id"].is_null());
    let states: Vec<&str> = third.values().map(|r| r["state"].as_str().unwrap()).collect();
    assert_eq!(states.iter().filter(|s| **s == "skipped").count(), 10);

    // The human form and `relume status`.
    let plain = relume(&["upload", "--server", &s.base, &expected[0]]).await;
    assert_eq!(plain.status, 0, "{}", plain.stderr);
    let texture = results[&expected[0]]["texture_id"].as_str().unwrap();
    assert!(plain.stdout.starts_with("skipped "), "{}", plain.stdout);
    assert!(plain.stdout.contains(texture), "{}", plain.stdout);
    let status = relume(&["status", "--server", &s.base, "--json", texture]).await;
    assert_eq!(status.status, 0, "{}", status.stderr);
    let shown: Value = serde_json::from_str(&status.stdout).unwrap();
    assert_eq!(
        (shown["id"].as_str(), shown["state"].as_str()),
        (Some(texture), Some("ready"))
    );
    let job = results[&expected[0]]["job_id"].as_str().unwrap();
    let status = relume(&["status", "--server", &s.base, "--json", job]).await;
    let shown: Value = serde_json::from_str(&status.stdout).unwrap();
    assert_eq!(
        (shown["id"].as_str(), shown["state"].as_str()),
        (Some(job), Some("succeeded"))
    );
    let recent = relume(&["status", "--server", &s.base]).await;
    assert_eq!(recent.status, 0, "{}", recent.stderr);
    assert_eq!(
        recent.stdout.matches("succeeded").count(),
        10,
        "{}",
        recent.stdout
    );
    let unknown = relume(&[
        "status",
        "--server",
        &s.base,
        "0191d2a0-0000-7000-8000-000000000000",
    ])
    .await;
    assert_eq!(unknown.status, 1);
    assert!(unknown.stderr.contains("not_found"), "{}", unknown.stderr);
    s.stop().await;
}

/// The names of a manifest's planes.
fn plane_names(manifest: &Value) -> Vec<String> {
    manifest["planes"]
        .as_array()
        .unwrap()
        .iter()
        .map(|p| p["name"].as_str().unwrap().to_string())
        .collect()
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn no_normals_fits_without_the_normal_planes_and_is_its_own_texture() {
    let s = NetServer::start(|_| {}).await;
    let work = tempfile::tempdir().unwrap();
    let dir = work.path().join("capture");
    capture_dir(&dir, 24, 24, 9);
    let path = dir.display().to_string();
    let upload = |extra: &'static [&'static str]| {
        let base = s.base.clone();
        let path = path.clone();
        async move {
            let mut args = vec!["upload", "--server", &base, "--json"];
            args.extend_from_slice(extra);
            args.push(&path);
            let run = relume(&args).await;
            assert_eq!(run.status, 0, "{extra:?}: {}\n{}", run.stdout, run.stderr);
            let results = run.results();
            assert_eq!(results.len(), 1);
            results[0].clone()
        }
    };

    let off = upload(&["--no-normals"]).await;
    assert_eq!(
        (off["state"].as_str(), off["uploaded"].as_bool()),
        (Some("succeeded"), Some(true)),
        "{off}"
    );
    let off_id = off["texture_id"].as_str().unwrap().to_string();
    let manifest = s.get(&format!("/v1/textures/{off_id}")).await;
    let names = plane_names(&manifest);
    assert!(!names.iter().any(|n| n == "nx" || n == "conf"), "{names:?}");
    // the normals route falls back to the coefficients
    let r = reqwest::get(format!("{}/v1/textures/{off_id}/normals/0/0/0.png", s.base))
        .await
        .unwrap();
    assert_eq!(r.status(), 200);
    assert_eq!(r.headers()["x-relume-normals"], "coefficients");

    // the default stores them: another texture, uploaded again
    let on = upload(&[]).await;
    assert_eq!(
        (on["state"].as_str(), on["uploaded"].as_bool()),
        (Some("succeeded"), Some(true)),
        "{on}"
    );
    let on_id = on["texture_id"].as_str().unwrap().to_string();
    assert_ne!(on_id, off_id);
    let names = plane_names(&s.get(&format!("/v1/textures/{on_id}")).await);
    assert_eq!(&names[names.len() - 3..], ["nx", "ny", "conf"]);

    // each option finds its own texture: skipped, nothing sent
    for (extra, id) in [(&["--no-normals"][..], &off_id), (&[][..], &on_id)] {
        let again = upload(extra).await;
        assert_eq!(again["state"], "skipped", "{extra:?}: {again}");
        assert_eq!(again["texture_id"].as_str(), Some(id.as_str()));
    }
    let sha = off["sha256"].as_str().unwrap();
    let found = s.get(&format!("/v1/textures?hash={sha}&normals=off")).await;
    let ids: Vec<&str> = found["textures"]
        .as_array()
        .unwrap()
        .iter()
        .map(|t| t["id"].as_str().unwrap())
        .collect();
    assert_eq!(ids, [off_id.as_str()]);
    s.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn an_upload_cut_off_halfway_leaves_nothing_and_can_be_sent_again() {
    let s = NetServer::start(|_| {}).await;
    let work = tempfile::tempdir().unwrap();
    let archive = work.path().join("a capture.zip");
    let bytes = common::capture_zip(32, 32, 8);
    std::fs::write(&archive, &bytes).unwrap();

    // Half the body, then the client's stream breaks off (as if killed).
    let half = Bytes::copy_from_slice(&bytes[..bytes.len() / 2]);
    let body = futures::stream::iter(vec![
        Ok::<Bytes, std::io::Error>(half),
        Err(std::io::Error::other("client killed")),
    ]);
    let cut = reqwest::Client::new()
        .post(format!("{}/v1/textures", s.base))
        .header("content-length", bytes.len())
        .body(reqwest::Body::wrap_stream(body))
        .send()
        .await;
    assert!(cut.is_err(), "the request broke off: {cut:?}");

    // The server notices the broken body and removes the spool file.
    let mut left = s.files_in("tmp");
    for _ in 0..200 {
        if left.is_empty() {
            break;
        }
        tokio::time::sleep(Duration::from_millis(50)).await;
        left = s.files_in("tmp");
    }
    assert_eq!(left, Vec::<String>::new());
    assert_eq!(s.get("/v1/textures").await["textures"], serde_json::json!([]));
    assert_eq!(s.get("/v1/jobs").await["jobs"], serde_json::json!([]));
    assert_eq!(s.files_in("captures"), Vec::<String>::new());
    let gc = relume::jobs::collect_garbage(&s.state.jobs, Duration::ZERO)
        .await
        .unwrap();
    assert_eq!((gc.temporary, gc.orphans), (0, 0), "nothing was left for cleanup");

    // The same archive, sent whole by `relume upload`.
    let archive_arg = archive.display().to_string();
    let run = relume(&["upload", "--server", &s.base, "--json", &archive_arg]).await;
    assert_eq!(run.status, 0, "{}", run.stderr);
    let r = &run.results()[0];
    assert_eq!(
        (r["state"].as_str(), r["uploaded"].as_bool()),
        (Some("succeeded"), Some(true))
    );
    assert_eq!(r["path"], archive_arg);
    use sha2::Digest;
    assert_eq!(r["sha256"], hex::encode(sha2::Sha256::digest(&bytes)));
    assert_eq!(r["bytes"], bytes.len() as u64);
    let textures = s.get("/v1/textures").await;
    assert_eq!(textures["textures"].as_array().unwrap().len(), 1);
    assert_eq!(textures["textures"][0]["id"], r["texture_id"]);
    assert_eq!(s.files_in("tmp"), Vec::<String>::new());
    s.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn list_filters_are_checked() {
    let s = NetServer::start(|c| c.no_worker = true).await;
    let client = reqwest::Client::new();
    for (query, code) in [
        ("/v1/textures?hash=abc", "bad_parameter"),
        (
            "/v1/textures?hash=0000000000000000000000000000000000000000000000000000000000000000&tile=100",
            "bad_tile_size",
        ),
        ("/v1/jobs?state=done", "bad_parameter"),
        ("/v1/jobs?limit=0", "bad_paging"),
        ("/v1/jobs?cursor=x", "bad_paging"),
    ] {
        let r = client.get(format!("{}{query}", s.base)).send().await.unwrap();
        assert_eq!(r.status(), 400, "{query}");
        let v: Value = r.json().await.unwrap();
        assert_eq!(v["error"]["code"], code, "{query}");
    }
    let none = s
        .get("/v1/textures?hash=00000000000000000000000000000000000000000000000000000000000000AA")
        .await;
    assert_eq!(none, serde_json::json!({"textures": [], "next_cursor": null}));
    // Jobs page like textures.
    for _ in 0..3 {
        let zip = common::capture_zip(
            4,
            4,
            6 + s.get("/v1/jobs").await["jobs"].as_array().unwrap().len(),
        );
        let r = client
            .post(format!("{}/v1/textures", s.base))
            .body(zip)
            .send()
            .await
            .unwrap();
        assert_eq!(r.status(), 202);
    }
    let page1 = s.get("/v1/jobs?state=queued&limit=2").await;
    assert_eq!(page1["jobs"].as_array().unwrap().len(), 2);
    let cursor = page1["next_cursor"].as_str().unwrap();
    assert_eq!(cursor, page1["jobs"][1]["id"].as_str().unwrap());
    let page2 = s
        .get(&format!("/v1/jobs?state=queued&limit=2&cursor={cursor}"))
        .await;
    assert_eq!(page2["jobs"].as_array().unwrap().len(), 1);
    assert!(page2["next_cursor"].is_null());
    assert!(page1["jobs"][0]["created"].as_str() >= page2["jobs"][0]["created"].as_str());
    s.stop().await;
}

/// `relume serve` in a child process; its address from its log.
struct Child {
    child: std::process::Child,
    base: String,
    /// The server's last log lines, for failure messages (a CI log then
    /// shows why a request failed, not only its public 5xx sentence).
    log: std::sync::Arc<std::sync::Mutex<std::collections::VecDeque<String>>>,
}

impl Child {
    fn log(&self) -> String {
        let lines = self.log.lock().unwrap();
        lines.iter().map(String::as_str).collect::<Vec<_>>().join("\n")
    }
}

impl Drop for Child {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

fn strip_ansi(s: &str) -> String {
    let mut out = String::new();
    let mut chars = s.chars();
    while let Some(c) = chars.next() {
        if c == '\u{1b}' {
            for d in chars.by_ref() {
                if d.is_ascii_alphabetic() {
                    break;
                }
            }
        } else {
            out.push(c);
        }
    }
    out
}

fn serve_child(data: &Path) -> Child {
    let mut child = std::process::Command::new(BIN)
        .args(["serve", "--bind", "127.0.0.1:0", "--data"])
        .arg(data)
        .env("RUST_LOG", "info")
        .env("NO_COLOR", "1")
        .stderr(std::process::Stdio::piped())
        .stdout(std::process::Stdio::null())
        .spawn()
        .unwrap();
    let stderr = child.stderr.take().unwrap();
    let (tx, rx) = std::sync::mpsc::channel();
    let log = std::sync::Arc::new(std::sync::Mutex::new(std::collections::VecDeque::new()));
    let kept = log.clone();
    std::thread::spawn(move || {
        let mut sent = false;
        for line in std::io::BufReader::new(stderr).lines().map_while(Result::ok) {
            let line = strip_ansi(&line);
            {
                let mut kept = kept.lock().unwrap();
                if kept.len() == 40 {
                    kept.pop_front();
                }
                kept.push_back(line.clone());
            }
            if !sent && line.contains("listening") {
                if let Some(addr) = line.split("addr=").nth(1) {
                    let _ = tx.send(addr.split_whitespace().next().unwrap_or("").to_string());
                    sent = true;
                }
            }
        }
    });
    let addr = rx
        .recv_timeout(Duration::from_secs(60))
        .expect("the server logs its address");
    Child {
        child,
        base: format!("http://{addr}"),
        log,
    }
}

/// A field of /proc/PID/status in bytes (`VmRSS`, `VmHWM`).
fn proc_kib(pid: u32, field: &str) -> u64 {
    let text = std::fs::read_to_string(format!("/proc/{pid}/status")).unwrap();
    let line = text
        .lines()
        .find(|l| l.starts_with(&format!("{field}:")))
        .unwrap_or_else(|| panic!("no {field}"));
    line.split_whitespace().nth(1).unwrap().parse::<u64>().unwrap() * 1024
}

/// A tar of a small valid capture followed by a `padding.bin` entry of
/// `padding` zero bytes, generated as it is sent.
fn big_tar(
    padding: u64,
) -> (
    u64,
    impl futures::Stream<Item = Result<Bytes, std::io::Error>> + Send,
) {
    let mut builder = tar::Builder::new(Vec::new());
    for (name, bytes) in common::capture_files(32, 32, 8) {
        let mut h = tar::Header::new_gnu();
        h.set_size(bytes.len() as u64);
        h.set_mode(0o644);
        builder.append_data(&mut h, name, bytes.as_slice()).unwrap();
    }
    let mut prefix = builder.into_inner().unwrap();
    prefix.truncate(prefix.len() - 1024); // drop the end-of-archive blocks
    let mut h = tar::Header::new_gnu();
    h.set_path("padding.bin").unwrap();
    h.set_size(padding);
    h.set_mode(0o644);
    h.set_cksum();
    prefix.extend_from_slice(h.as_bytes());
    const MIB: u64 = 1 << 20;
    assert_eq!(padding % MIB, 0);
    let zeros = Bytes::from(vec![0u8; MIB as usize]);
    let total = prefix.len() as u64 + padding + 1024;
    let chunks = std::iter::once(Bytes::from(prefix))
        .chain((0..padding / MIB).map(move |_| zeros.clone()))
        .chain(std::iter::once(Bytes::from(vec![0u8; 1024])))
        .map(Ok);
    (total, futures::stream::iter(chunks))
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_1_gib_upload_is_received_with_bounded_memory() {
    // Under the target folder, not /tmp: the spool holds the whole GiB, and
    // /tmp may be a small RAM disk where the build's own disk is not.
    let data = tempfile::tempdir_in(env!("CARGO_TARGET_TMPDIR")).unwrap();
    let server = serve_child(&data.path().join("data dir"));
    let client = reqwest::Client::new();
    let mut ready = false;
    for _ in 0..200 {
        if let Ok(r) = client.get(format!("{}/readyz", server.base)).send().await {
            ready = r.status().is_success();
            if ready {
                break;
            }
        }
        tokio::time::sleep(Duration::from_millis(50)).await;
    }
    assert!(ready);
    let pid = server.child.id();
    let idle = proc_kib(pid, "VmRSS");

    let (total, body) = big_tar(1 << 30);
    let r = client
        .post(format!("{}/v1/textures?name=big", server.base))
        .header("content-length", total)
        .body(reqwest::Body::wrap_stream(body))
        .send()
        .await
        .unwrap();
    if r.status() != 202 {
        let (status, body) = (r.status(), r.text().await.unwrap());
        let free = std::process::Command::new("df")
            .args(["-h", &data.path().to_string_lossy()])
            .output()
            .map(|o| String::from_utf8_lossy(&o.stdout).into_owned())
            .unwrap_or_default();
        panic!(
            "{status}: {body}\nfree space:\n{free}\nserver log:\n{}",
            server.log()
        );
    }
    let ids: Value = r.json().await.unwrap();
    let job = ids["job_id"].as_str().unwrap();
    let mut state = Value::Null;
    for _ in 0..1200 {
        state = client
            .get(format!("{}/v1/jobs/{job}", server.base))
            .send()
            .await
            .unwrap()
            .json()
            .await
            .unwrap();
        if state["state"] == "succeeded" || state["state"] == "failed" {
            break;
        }
        tokio::time::sleep(Duration::from_millis(100)).await;
    }
    assert_eq!(
        state["state"],
        "succeeded",
        "{state}\nserver log:\n{}",
        server.log()
    );
    let peak = proc_kib(pid, "VmHWM");
    let growth = peak.saturating_sub(idle);
    eprintln!(
        "1 GiB upload ({total} bytes): idle RSS {} MiB, peak RSS {} MiB, growth {} MiB",
        idle >> 20,
        peak >> 20,
        growth >> 20
    );
    assert!(growth < 300 << 20, "peak RSS grew by {} MiB", growth >> 20);
    // The capture blob is gone once fitted; nothing is left in the spool.
    assert_eq!(
        list_files(&data.path().join("data dir/tmp")),
        Vec::<String>::new()
    );
    assert_eq!(
        list_files(&data.path().join("data dir/captures")),
        Vec::<String>::new()
    );
}
