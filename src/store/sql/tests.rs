//! Unit tests of the parent module.

use super::*;

#[test]
fn sqlite_urls_escape_characters_that_end_the_path() {
    assert_eq!(
        sqlite_url(Path::new("/data/a b?#%/relume.db")),
        "sqlite:///data/a b%3F%23%25/relume.db?mode=rwc"
    );
}

#[test]
fn redact_hides_passwords_only() {
    assert_eq!(redact("postgres://u:secret@h/db"), "postgres://u:***@h/db");
    assert_eq!(redact("sqlite:///x.db"), "sqlite:///x.db");
}

use crate::store::testing::PgTestDb;

/// What keeps a test database alive: a temporary folder or a PostgreSQL database.
#[allow(dead_code)]
enum Guard {
    Sqlite(tempfile::TempDir),
    Postgres(PgTestDb),
}

impl Guard {
    /// Another connection pool on the same database (a second process).
    async fn connect(&self) -> SqlMetaStore {
        let url = match self {
            Guard::Sqlite(dir) => sqlite_url(&dir.path().join("relume.db")),
            Guard::Postgres(db) => db.url.clone(),
        };
        SqlMetaStore::connect(&url, 4).await.unwrap()
    }
}

async fn sqlite_store() -> (Guard, SqlMetaStore) {
    let guard = Guard::Sqlite(tempfile::tempdir().unwrap());
    let store = guard.connect().await;
    (guard, store)
}

/// `None` when the test is skipped (no server, and none required).
async fn postgres_store() -> Option<(Guard, SqlMetaStore)> {
    let guard = Guard::Postgres(PgTestDb::create().await?);
    let store = guard.connect().await;
    assert_eq!(store.backend(), "postgres");
    Some((guard, store))
}

/// Runs each behaviour test (an `async fn(&SqlMetaStore, &Guard)`) on a
/// fresh SQLite file (`NAME::sqlite`) and a fresh PostgreSQL database
/// (`NAME::postgres`).
macro_rules! on_both_backends {
    ($($name:ident),* $(,)?) => {$(
        mod $name {
            #[tokio::test(flavor = "multi_thread", worker_threads = 2)]
            async fn sqlite() {
                let (guard, store) = super::sqlite_store().await;
                super::$name(&store, &guard).await;
                store.close().await;
            }

            #[tokio::test(flavor = "multi_thread", worker_threads = 2)]
            async fn postgres() {
                let Some((guard, store)) = super::postgres_store().await else {
                    return;
                };
                super::$name(&store, &guard).await;
                store.close().await;
            }
        }
    )*};
}

fn new_pair(sha: &str, created_at: i64) -> (NewTexture, NewJob) {
    let texture = NewTexture {
        id: Uuid::now_v7(),
        name: Some(format!("t-{sha}")),
        source_sha256: sha.to_string(),
        fit_key: "bits=8".to_string(),
        visibility: crate::store::Visibility::Public,
        created_at,
    };
    let job = NewJob {
        id: Uuid::now_v7(),
        texture_id: texture.id,
        fit_options: "{}".to_string(),
        capture_key: format!("captures/{}", texture.id),
        created_at,
    };
    (texture, job)
}

async fn texture_and_job_rows_round_trip_and_dedupe(store: &SqlMetaStore, _guard: &Guard) {
    let (t, j) = new_pair("aa", 1000);
    store.create_texture_with_job(&t, &j).await.unwrap();
    let row = store.texture(t.id).await.unwrap().unwrap();
    assert_eq!(row.state, TextureState::Pending);
    assert_eq!(row.name.as_deref(), Some("t-aa"));
    assert_eq!(
        (row.archive_key, row.archive_bytes, row.manifest),
        (None, None, None)
    );
    assert_eq!(row.created_at, 1000);
    let job = store.job(j.id).await.unwrap().unwrap();
    assert_eq!(
        (job.state, job.attempts, job.texture_id),
        (JobState::Queued, 0, t.id)
    );
    assert_eq!(store.job_of_texture(t.id).await.unwrap().unwrap().id, j.id);
    assert_eq!(
        store.texture_by_source("aa", "bits=8").await.unwrap().unwrap().id,
        t.id
    );
    assert!(store.texture_by_source("aa", "bits=16").await.unwrap().is_none());

    // Same source and options: refused, and nothing of the second pair lands.
    let (mut t2, mut j2) = new_pair("aa", 2000);
    t2.name = None;
    j2.texture_id = t2.id;
    assert!(matches!(
        store.create_texture_with_job(&t2, &j2).await,
        Err(StoreError::Duplicate { .. })
    ));
    assert!(store.texture(t2.id).await.unwrap().is_none());
    assert!(store.job(j2.id).await.unwrap().is_none());
    assert!(store.texture(Uuid::now_v7()).await.unwrap().is_none());
}

async fn claim_complete_and_the_claim_guard(store: &SqlMetaStore, _guard: &Guard) {
    let (t1, j1) = new_pair("one", 1);
    let (t2, j2) = new_pair("two", 2);
    store.create_texture_with_job(&t1, &j1).await.unwrap();
    store.create_texture_with_job(&t2, &j2).await.unwrap();

    // Oldest first, one claimant each.
    let c1 = store.claim_job("w1", 10).await.unwrap().unwrap();
    assert_eq!((c1.id, c1.state, c1.attempts), (j1.id, JobState::Running, 1));
    assert_eq!(
        (c1.claimed_by.as_deref(), c1.heartbeat_at),
        (Some("w1"), Some(10))
    );
    let c2 = store.claim_job("w2", 11).await.unwrap().unwrap();
    assert_eq!(c2.id, j2.id);
    assert!(store.claim_job("w3", 12).await.unwrap().is_none());

    let w1 = Claim::of(&c1, "w1");
    let w2 = Claim::of(&c2, "w2");
    assert!(store.heartbeat(&w1, "fit", 0.5, 20).await.unwrap());
    assert!(
        !store
            .heartbeat(
                &Claim {
                    job: j1.id,
                    ..w2.clone()
                },
                "fit",
                0.9,
                20
            )
            .await
            .unwrap(),
        "not w2's job"
    );
    let job = store.job(j1.id).await.unwrap().unwrap();
    assert_eq!(
        (job.stage.as_str(), job.progress, job.heartbeat_at),
        ("fit", 0.5, Some(20))
    );

    assert!(!store
        .complete_job(
            &Claim {
                job: j1.id,
                ..w2.clone()
            },
            t1.id,
            "k",
            5,
            "{}",
            30
        )
        .await
        .unwrap());
    assert!(store
        .complete_job(&w1, t1.id, "textures/x", 5, "{\"a\":1}", 30)
        .await
        .unwrap());
    let tex = store.texture(t1.id).await.unwrap().unwrap();
    assert_eq!(tex.state, TextureState::Ready);
    assert_eq!(
        (tex.archive_key.as_deref(), tex.archive_bytes),
        (Some("textures/x"), Some(5))
    );
    assert_eq!(tex.manifest.as_deref(), Some("{\"a\":1}"));
    let job = store.job(j1.id).await.unwrap().unwrap();
    assert_eq!(
        (job.state, job.progress, job.finished_at),
        (JobState::Succeeded, 1.0, Some(30))
    );
    assert!(
        !store.heartbeat(&w1, "late", 0.1, 40).await.unwrap(),
        "finished jobs take no writes"
    );

    assert!(store.fail_job(&w2, "bad_capture", "no", 31).await.unwrap());
    let job = store.job(j2.id).await.unwrap().unwrap();
    assert_eq!(
        (job.state, job.error_code.as_deref()),
        (JobState::Failed, Some("bad_capture"))
    );
    assert_eq!(
        store.texture(t2.id).await.unwrap().unwrap().state,
        TextureState::Failed
    );

    let mut counts = store.count_jobs().await.unwrap();
    counts.sort_by_key(|c| c.0.as_str());
    assert_eq!(counts, vec![(JobState::Failed, 1), (JobState::Succeeded, 1)]);
    assert_eq!(
        store.live_blob_keys().await.unwrap(),
        vec!["textures/x".to_string()]
    );
}

async fn release_and_recovery_requeue_or_abandon(store: &SqlMetaStore, _guard: &Guard) {
    let (t, j) = new_pair("r", 1);
    store.create_texture_with_job(&t, &j).await.unwrap();

    // A graceful release does not use up an attempt.
    let c = store.claim_job("w", 10).await.unwrap().unwrap();
    assert!(store.release_job(&Claim::of(&c, "w"), 11).await.unwrap());
    let job = store.job(j.id).await.unwrap().unwrap();
    assert_eq!(
        (job.state, job.attempts, job.claimed_by),
        (JobState::Queued, 0, None)
    );

    // Crashes: a fresh heartbeat is not stale; an old one is re-queued
    // until the attempts are used up, then the job is abandoned.
    for attempt in 1..=2u32 {
        let c = store.claim_job("w", 100).await.unwrap().unwrap();
        assert_eq!(c.attempts, attempt);
        assert_eq!(
            store.recover_jobs(100, 2, 150).await.unwrap(),
            Recovery::default()
        );
        let r = store.recover_jobs(101, 2, 150).await.unwrap();
        if attempt < 2 {
            assert_eq!(
                r,
                Recovery {
                    requeued: 1,
                    abandoned: 0
                }
            );
            assert_eq!(store.job(j.id).await.unwrap().unwrap().state, JobState::Queued);
            // The dead worker's late writes are refused.
            assert!(!store
                .heartbeat(&Claim::of(&c, "w"), "fit", 0.9, 160)
                .await
                .unwrap());
        } else {
            assert_eq!(
                r,
                Recovery {
                    requeued: 0,
                    abandoned: 1
                }
            );
        }
    }
    let job = store.job(j.id).await.unwrap().unwrap();
    assert_eq!(
        (job.state, job.error_code.as_deref()),
        (JobState::Failed, Some("abandoned"))
    );
    assert!(job.error_message.unwrap().contains("2 attempts"));
    assert_eq!(
        store.texture(t.id).await.unwrap().unwrap().state,
        TextureState::Failed
    );
    assert!(store.live_blob_keys().await.unwrap().is_empty());
}

async fn listing_pages_newest_first_and_delete_removes_jobs(store: &SqlMetaStore, _guard: &Guard) {
    let mut ids = Vec::new();
    for i in 0..5 {
        let (t, j) = new_pair(&format!("s{i}"), i);
        store.create_texture_with_job(&t, &j).await.unwrap();
        ids.push((t.id, j.id));
    }
    let page1 = store.list_textures(None, 2, false).await.unwrap();
    assert_eq!(
        page1.iter().map(|t| t.id).collect::<Vec<_>>(),
        vec![ids[4].0, ids[3].0]
    );
    let page2 = store.list_textures(Some(page1[1].id), 2, false).await.unwrap();
    assert_eq!(
        page2.iter().map(|t| t.id).collect::<Vec<_>>(),
        vec![ids[2].0, ids[1].0]
    );
    let page3 = store.list_textures(Some(page2[1].id), 2, false).await.unwrap();
    assert_eq!(page3.iter().map(|t| t.id).collect::<Vec<_>>(), vec![ids[0].0]);

    let deleted = store.delete_texture(ids[2].0).await.unwrap().unwrap();
    assert_eq!(deleted.id, ids[2].0);
    assert!(store.texture(ids[2].0).await.unwrap().is_none());
    assert!(store.job(ids[2].1).await.unwrap().is_none());
    assert!(store.delete_texture(ids[2].0).await.unwrap().is_none());
    assert_eq!(store.list_textures(None, 10, false).await.unwrap().len(), 4);
}

async fn jobs_list_by_state_in_pages_and_textures_by_hash(store: &SqlMetaStore, _guard: &Guard) {
    let mut ids = Vec::new();
    for i in 0..5 {
        let (t, j) = new_pair(&format!("h{i}"), i);
        store.create_texture_with_job(&t, &j).await.unwrap();
        ids.push((t.id, j.id));
    }
    let running = store.claim_job("w", 10).await.unwrap().unwrap();
    assert_eq!(running.id, ids[0].1);
    let all = store.list_jobs(None, None, 10, false).await.unwrap();
    assert_eq!(
        all.iter().map(|j| j.id).collect::<Vec<_>>(),
        ids.iter().rev().map(|p| p.1).collect::<Vec<_>>()
    );
    let queued = store
        .list_jobs(Some(JobState::Queued), None, 2, false)
        .await
        .unwrap();
    assert_eq!(
        queued.iter().map(|j| j.id).collect::<Vec<_>>(),
        vec![ids[4].1, ids[3].1]
    );
    let rest = store
        .list_jobs(Some(JobState::Queued), Some(queued[1].id), 10, false)
        .await
        .unwrap();
    assert_eq!(
        rest.iter().map(|j| j.id).collect::<Vec<_>>(),
        vec![ids[2].1, ids[1].1]
    );
    let only_running = store
        .list_jobs(Some(JobState::Running), None, 10, false)
        .await
        .unwrap();
    assert_eq!(
        only_running.iter().map(|j| j.id).collect::<Vec<_>>(),
        vec![ids[0].1]
    );
    assert!(store
        .list_jobs(Some(JobState::Failed), None, 10, false)
        .await
        .unwrap()
        .is_empty());

    let by_hash = store.textures_by_sha256("h3", 10, false).await.unwrap();
    assert_eq!(by_hash.iter().map(|t| t.0.id).collect::<Vec<_>>(), vec![ids[3].0]);
    // the newest job of the texture comes with it, from the same query
    assert_eq!(by_hash[0].1, Some(ids[3].1));
    assert!(store
        .textures_by_sha256("nope", 10, false)
        .await
        .unwrap()
        .is_empty());
}

async fn the_queue_is_fifo_by_created_time_not_by_insertion(store: &SqlMetaStore, _guard: &Guard) {
    // Inserted newest first: the claim still takes the oldest.
    let (late_t, late_j) = new_pair("late", 300);
    let (mid_t, mid_j) = new_pair("mid", 200);
    let (early_t, early_j) = new_pair("early", 100);
    for (t, j) in [(&late_t, &late_j), (&mid_t, &mid_j), (&early_t, &early_j)] {
        store.create_texture_with_job(t, j).await.unwrap();
    }
    let order: Vec<Uuid> = [
        store.claim_job("w", 400).await.unwrap().unwrap().id,
        store.claim_job("w", 401).await.unwrap().unwrap().id,
        store.claim_job("w", 402).await.unwrap().unwrap().id,
    ]
    .to_vec();
    assert_eq!(order, vec![early_j.id, mid_j.id, late_j.id]);
}

async fn a_late_attempt_cannot_commit_after_its_job_was_requeued(store: &SqlMetaStore, _guard: &Guard) {
    let (t, j) = new_pair("late", 1);
    store.create_texture_with_job(&t, &j).await.unwrap();
    // The same worker name twice: only the attempt tells the claims apart.
    let first = Claim::of(&store.claim_job("w", 10).await.unwrap().unwrap(), "w");
    assert_eq!(store.recover_jobs(11, 5, 20).await.unwrap().requeued, 1);
    let second = Claim::of(&store.claim_job("w", 30).await.unwrap().unwrap(), "w");
    assert_eq!((first.attempt, second.attempt), (1, 2));
    assert!(!store.heartbeat(&first, "fit", 0.5, 31).await.unwrap());
    assert!(!store.fail_job(&first, "x", "late", 32).await.unwrap());
    assert!(!store.release_job(&first, 32).await.unwrap());
    assert!(!store
        .complete_job(&first, t.id, "textures/first", 1, "{}", 33)
        .await
        .unwrap());
    let tex = store.texture(t.id).await.unwrap().unwrap();
    assert_eq!((tex.state, tex.archive_key), (TextureState::Pending, None));
    assert!(store
        .complete_job(&second, t.id, "textures/second", 2, "{}", 34)
        .await
        .unwrap());
    assert!(
        !store
            .complete_job(&second, t.id, "textures/again", 3, "{}", 35)
            .await
            .unwrap(),
        "committed once"
    );
    let tex = store.texture(t.id).await.unwrap().unwrap();
    assert_eq!(
        (tex.state, tex.archive_key.as_deref(), tex.archive_bytes),
        (TextureState::Ready, Some("textures/second"), Some(2))
    );
    let job = store.job(j.id).await.unwrap().unwrap();
    assert_eq!(
        (job.state, job.attempts, job.claimed_by),
        (JobState::Succeeded, 2, None)
    );
}

async fn racing_claimants_take_each_job_once(store: &SqlMetaStore, guard: &Guard) {
    const JOBS: usize = 24;
    let mut all = Vec::new();
    for i in 0..JOBS {
        let (t, j) = new_pair(&format!("race{i}"), i as i64);
        store.create_texture_with_job(&t, &j).await.unwrap();
        all.push(j.id);
    }
    // Two "processes" (pools), four claimants each, all at once.
    let other = std::sync::Arc::new(guard.connect().await);
    let mine = std::sync::Arc::new(guard.connect().await);
    let mut tasks = Vec::new();
    for n in 0..8 {
        let pool = if n % 2 == 0 { other.clone() } else { mine.clone() };
        tasks.push(tokio::spawn(async move {
            let worker = format!("w{n}");
            let mut got = Vec::new();
            while let Some(job) = pool.claim_job(&worker, 100).await.unwrap() {
                got.push(Claim::of(&job, &worker));
            }
            got
        }));
    }
    let mut claims = Vec::new();
    for t in tasks {
        claims.extend(t.await.unwrap());
    }
    let mut ids: Vec<Uuid> = claims.iter().map(|c| c.job).collect();
    ids.sort();
    let mut expected = all.clone();
    expected.sort();
    assert_eq!(ids, expected, "every job claimed exactly once");
    assert!(claims.iter().all(|c| c.attempt == 1));

    // Each claimant completes while a reaper, believing every worker dead,
    // re-queues running jobs and a rival claims them: per job exactly one
    // of the two commits lands.
    let mut races = Vec::new();
    for claim in claims {
        let (a, b) = (mine.clone(), other.clone());
        races.push(tokio::spawn(async move {
            let job = a.job(claim.job).await.unwrap().unwrap();
            let key = format!("textures/{}-1", claim.job);
            let commit = {
                let (a, claim, key) = (a.clone(), claim.clone(), key.clone());
                tokio::spawn(async move {
                    a.complete_job(&claim, job.texture_id, &key, 1, "{}", 200)
                        .await
                        .unwrap()
                })
            };
            let rival = tokio::spawn(async move {
                b.recover_jobs(i64::MAX, 1000, 200).await.unwrap();
                // Whatever is queued now: it may be another race's job.
                let next = b.claim_job("rival", 201).await.unwrap()?;
                let key = format!("textures/{}-{}", next.id, next.attempts);
                let won = b
                    .complete_job(&Claim::of(&next, "rival"), next.texture_id, &key, 2, "{}", 202)
                    .await
                    .unwrap();
                Some((next.id, won))
            });
            (claim.job, commit.await.unwrap(), rival.await.unwrap())
        }));
    }
    let mut wins = std::collections::HashMap::<Uuid, u32>::new();
    for r in races {
        let (job, first_won, rival) = r.await.unwrap();
        *wins.entry(job).or_default() += first_won as u32;
        if let Some((job, true)) = rival {
            *wins.entry(job).or_default() += 1;
        }
    }
    // Jobs a rival re-queued and nobody claimed again are queued; claim and
    // finish them, so that every job ends with exactly one commit.
    while let Some(job) = store.claim_job("last", 300).await.unwrap() {
        let key = format!("textures/{}-{}", job.id, job.attempts);
        assert!(store
            .complete_job(&Claim::of(&job, "last"), job.texture_id, &key, 3, "{}", 301)
            .await
            .unwrap());
        *wins.entry(job.id).or_default() += 1;
    }
    for id in &all {
        assert_eq!(wins.get(id).copied(), Some(1), "job {id}: one commit");
        let job = store.job(*id).await.unwrap().unwrap();
        assert_eq!(job.state, JobState::Succeeded);
        let tex = store.texture(job.texture_id).await.unwrap().unwrap();
        assert_eq!(tex.state, TextureState::Ready);
        assert_eq!(
            tex.archive_key,
            Some(format!("textures/{id}-{}", job.attempts)),
            "the texture holds the archive of the attempt that won"
        );
    }
    other.close().await;
    mine.close().await;
}

async fn a_reopened_database_keeps_its_rows(store: &SqlMetaStore, guard: &Guard) {
    let (t, j) = new_pair("keep", 1);
    store.create_texture_with_job(&t, &j).await.unwrap();
    // Another pool: migrations are not re-applied, the rows are there.
    let again = guard.connect().await;
    assert_eq!(again.texture(t.id).await.unwrap().unwrap().source_sha256, "keep");
    assert!(again.ping().await.is_ok());
    again.close().await;
}

on_both_backends!(
    texture_and_job_rows_round_trip_and_dedupe,
    claim_complete_and_the_claim_guard,
    release_and_recovery_requeue_or_abandon,
    listing_pages_newest_first_and_delete_removes_jobs,
    jobs_list_by_state_in_pages_and_textures_by_hash,
    the_queue_is_fifo_by_created_time_not_by_insertion,
    a_late_attempt_cannot_commit_after_its_job_was_requeued,
    racing_claimants_take_each_job_once,
    a_reopened_database_keeps_its_rows,
    tokens_are_found_by_hash_listed_and_revoked,
    private_textures_and_their_jobs_are_left_out_of_public_lists,
);

async fn tokens_are_found_by_hash_listed_and_revoked(store: &SqlMetaStore, _guard: &Guard) {
    assert!(!store.has_active_tokens(5000).await.unwrap());
    let row = |name: &str, scope: Scope, created_at: i64, expires_at: Option<i64>| TokenRow {
        id: Uuid::now_v7(),
        name: name.to_string(),
        scope,
        hash: format!("hash-of-{name}"),
        created_at,
        expires_at,
        revoked_at: None,
    };
    let reader = row("reader", Scope::Read, 1000, None);
    let brief = row("brief", Scope::Admin, 2000, Some(3000));
    store.create_token(&reader).await.unwrap();
    store.create_token(&brief).await.unwrap();
    assert_eq!(
        store.token_by_hash("hash-of-reader").await.unwrap(),
        Some(reader.clone())
    );
    assert_eq!(store.token_by_hash("hash-of-nobody").await.unwrap(), None);
    let listed = store.list_tokens().await.unwrap();
    assert_eq!(listed, vec![brief.clone(), reader.clone()]);
    assert!(store.has_active_tokens(5000).await.unwrap());
    assert!(store.revoke_token(reader.id, 4000).await.unwrap());
    assert!(
        !store.revoke_token(reader.id, 4500).await.unwrap(),
        "revoked once only"
    );
    assert!(!store.revoke_token(Uuid::now_v7(), 4500).await.unwrap());
    let revoked = store.token_by_hash("hash-of-reader").await.unwrap().unwrap();
    assert_eq!(revoked.revoked_at, Some(4000));
    assert!(!revoked.is_active(4001));
    // the other one expired at 3000: no active token is left
    assert!(store.has_active_tokens(2999).await.unwrap());
    assert!(!store.has_active_tokens(5000).await.unwrap());
}

async fn private_textures_and_their_jobs_are_left_out_of_public_lists(store: &SqlMetaStore, _guard: &Guard) {
    let (open, open_job) = new_pair("same", 1);
    let (mut hidden, mut hidden_job) = new_pair("same", 2);
    hidden.fit_key = "bits=16".into();
    hidden.visibility = Visibility::Private;
    hidden_job.texture_id = hidden.id;
    store.create_texture_with_job(&open, &open_job).await.unwrap();
    store.create_texture_with_job(&hidden, &hidden_job).await.unwrap();
    assert_eq!(
        store.texture(hidden.id).await.unwrap().unwrap().visibility,
        Visibility::Private
    );
    let ids = |rows: Vec<TextureRow>| rows.into_iter().map(|t| t.id).collect::<Vec<_>>();
    assert_eq!(
        ids(store.list_textures(None, 10, true).await.unwrap()),
        vec![open.id]
    );
    assert_eq!(
        ids(store.list_textures(None, 10, false).await.unwrap()),
        vec![hidden.id, open.id]
    );
    let jobs = |rows: Vec<JobRow>| rows.into_iter().map(|j| j.id).collect::<Vec<_>>();
    assert_eq!(
        jobs(store.list_jobs(None, None, 10, true).await.unwrap()),
        vec![open_job.id]
    );
    assert_eq!(
        jobs(
            store
                .list_jobs(Some(JobState::Queued), None, 10, true)
                .await
                .unwrap()
        ),
        vec![open_job.id]
    );
    let by_hash = store.textures_by_sha256("same", 10, true).await.unwrap();
    assert_eq!(
        by_hash,
        vec![(store.texture(open.id).await.unwrap().unwrap(), Some(open_job.id))]
    );
    assert_eq!(
        store.textures_by_sha256("same", 10, false).await.unwrap().len(),
        2
    );
    // made public, it is listed
    assert!(store
        .set_visibility(hidden.id, Visibility::Public, 9)
        .await
        .unwrap());
    assert!(!store
        .set_visibility(Uuid::now_v7(), Visibility::Public, 9)
        .await
        .unwrap());
    assert_eq!(store.list_textures(None, 10, true).await.unwrap().len(), 2);
}

#[tokio::test]
async fn a_reopened_sqlite_file_keeps_its_rows() {
    let dir = tempfile::tempdir().unwrap();
    let url = sqlite_url(&dir.path().join("relume.db"));
    let (t, j) = new_pair("keep", 1);
    {
        let store = SqlMetaStore::connect(&url, 2).await.unwrap();
        store.create_texture_with_job(&t, &j).await.unwrap();
        store.close().await;
    }
    let store = SqlMetaStore::connect(&url, 2).await.unwrap();
    assert_eq!(store.texture(t.id).await.unwrap().unwrap().source_sha256, "keep");
    assert!(store.ping().await.is_ok());
}

#[tokio::test]
async fn bad_database_urls_are_refused() {
    assert!(matches!(
        SqlMetaStore::connect("mysql://x/y", 1).await,
        Err(StoreError::BadUrl { .. })
    ));
}
