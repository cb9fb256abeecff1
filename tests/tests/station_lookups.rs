//! The panels' lookups run off the frame: a records database that takes 200 ms a query (a
//! test double around the real one) delays the review's answer, never the station's updates.

mod common;

use std::sync::atomic::{AtomicBool, AtomicUsize, Ordering};
use std::sync::{Arc, Mutex};
use std::thread::ThreadId;
use std::time::{Duration, Instant};

use bevy::prelude::*;
use station::config::{Dirs, RigChoice};
use station::lookups::{Answers, History, HistoryFrom, HistorySource, Lookup, RecordsDatabase};
use station::rig_link::RigStatus;

use common::headless_station;

/// The real records database behind a 200 ms wait per query, as a loaded server would be.
struct SlowDatabase {
    inner: RecordsDatabase,
    in_query: AtomicBool,
    queries: AtomicUsize,
    thread: Mutex<Option<ThreadId>>,
}

impl HistorySource for SlowDatabase {
    fn history(&self, trainee: &str) -> Result<History, String> {
        self.in_query.store(true, Ordering::SeqCst);
        *self.thread.lock().unwrap() = Some(std::thread::current().id());
        std::thread::sleep(Duration::from_millis(200));
        let answer = self.inner.history(trainee);
        self.queries.fetch_add(1, Ordering::SeqCst);
        self.in_query.store(false, Ordering::SeqCst);
        answer
    }
}

#[test]
fn a_slow_records_database_does_not_slow_the_frame() {
    let tmp = tempfile::tempdir().unwrap();
    let mut app = headless_station(tmp.path(), &["T1"], RigChoice::Simulated);
    let dirs = app.world().resource::<Dirs>().clone();
    let slow = Arc::new(SlowDatabase {
        inner: RecordsDatabase(dirs),
        in_query: AtomicBool::new(false),
        queries: AtomicUsize::new(0),
        thread: Mutex::new(None),
    });
    app.insert_resource(HistoryFrom(slow.clone()));
    app.update();

    // Three reviews asked at once: 600 ms of database time.
    for _ in 0..3 {
        app.world_mut().write_message(Lookup::History {
            trainee: "scripted trainee".into(),
        });
    }
    let started = Instant::now();
    let (mut frames, mut frames_during_a_query) = (0usize, 0usize);
    let device_time = |app: &App| {
        app.world()
            .resource::<RigStatus>()
            .state
            .as_ref()
            .map_or(0, |s| s.time_ms)
    };
    let telemetry_before = device_time(&app);
    loop {
        assert!(
            started.elapsed() < Duration::from_secs(20),
            "no answer in 20 s"
        );
        app.update();
        frames += 1;
        if slow.in_query.load(Ordering::SeqCst) {
            frames_during_a_query += 1;
        }
        let answers = app.world().resource::<Answers>();
        if answers.pending == 0 && slow.queries.load(Ordering::SeqCst) == 3 {
            break;
        }
        std::thread::sleep(Duration::from_millis(5));
    }
    let answers = app.world().resource::<Answers>();
    let history = answers
        .history_of("scripted trainee")
        .expect("the review got its answer");
    assert_eq!(
        history.as_ref().map(Vec::len),
        Ok(0),
        "a new trainee has no trials"
    );
    // Done on the worker, not in a system on this thread...
    assert_ne!(
        slow.thread.lock().unwrap().expect("queried"),
        std::thread::current().id()
    );
    // ...so the station kept updating while the database was busy: a query inside an update
    // would have ended before the update returned, and no frame would see one in progress.
    assert!(
        frames_during_a_query >= 10,
        "{frames_during_a_query} of {frames} frames ran while a query was in progress"
    );
    // And the rig's telemetry kept arriving meanwhile.
    assert!(device_time(&app) > telemetry_before);
}
