//! The lab's server killed (SIGKILL) and started again while eight stations write: once the
//! syncs settle every trial is on the server, once. A test binary of its own, because it
//! takes the shared test server down.

mod support;

use std::time::Duration;

/// One station of the benchmark, as a process.
#[test]
#[ignore = "run by the test as a station"]
fn bench_station_child() {
    support::bench_station();
}

#[test]
fn the_server_killed_in_the_middle_of_a_run_loses_no_trial_and_doubles_none() {
    let Some(admin) = support::admin_url() else {
        return;
    };
    let url = support::fresh_database(&admin, "lab_server_killed");
    let bench = {
        let url = url.clone();
        // 8 × 200 trials, 10 ms apart: about 2 s of writing.
        std::thread::spawn(move || support::bench(&url, 8, 200, 10))
    };
    std::thread::sleep(Duration::from_millis(900));
    support::server("kill");
    eprintln!("server killed");
    std::thread::sleep(Duration::from_millis(1500));
    support::server("start");
    eprintln!("server started again");
    let r = bench.join().unwrap();
    eprintln!("{r:?}");
    assert_eq!(r.written, 1600);
    assert_eq!(r.read_back, 1600);
    assert_eq!(r.duplicates, 0);
    assert_eq!(r.lost, 0);
}
