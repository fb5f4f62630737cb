//! A `relume serve` child process on a free loopback port, killed when
//! dropped; `start` returns once `/readyz` answers 200. Shared by
//! tests/hostile.rs and tests/faults.rs (needs `mod http1` beside it).
#![allow(dead_code)]
use std::path::Path;
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

pub struct ChildServer {
    pub child: Child,
    pub base: String,
}

impl Drop for ChildServer {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

impl ChildServer {
    /// Starts `relume serve --data DATA` with the backend variables cleared;
    /// `configure` adds arguments, a working folder or environment.
    pub fn start(data: &Path, configure: impl FnOnce(&mut Command)) -> ChildServer {
        let port = std::net::TcpListener::bind("127.0.0.1:0")
            .unwrap()
            .local_addr()
            .unwrap()
            .port();
        let mut cmd = Command::new(env!("CARGO_BIN_EXE_relume"));
        cmd.args(["serve", "--bind", &format!("127.0.0.1:{port}"), "--data"])
            .arg(data)
            .env_remove("RELUME_DATABASE_URL")
            .env_remove("RELUME_STORAGE_URL")
            .env("RUST_LOG", "warn")
            .stdout(Stdio::null())
            .stderr(Stdio::null());
        configure(&mut cmd);
        let s = ChildServer {
            child: cmd.spawn().unwrap(),
            base: format!("http://127.0.0.1:{port}"),
        };
        let deadline = Instant::now() + Duration::from_secs(30);
        while Instant::now() < deadline {
            if super::http1::blocking_get(&format!("{}/readyz", s.base)).is_ok_and(|c| c == 200) {
                return s;
            }
            std::thread::sleep(Duration::from_millis(25));
        }
        panic!("server did not become ready");
    }
}
