//! The simulated rig in-process and the same firmware logic served over a pseudo-terminal
//! are one piece of code: the same excitation gives the same measurement on both.

use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};

use link::device::{DeviceConfig, DeviceCore};
use link::rig::{Rig, SerialRig, SimClock, SimulatedRig};

#[test]
fn in_process_and_pty_rigs_measure_the_same() {
    let config = DeviceConfig {
        noise: None,
        ..DeviceConfig::default()
    };
    let pty = link::pty::Pty::open().unwrap();
    let port = pty.path().to_str().unwrap().to_string();
    let stop = Arc::new(AtomicBool::new(false));
    let server = {
        let (stop, config) = (stop.clone(), config.clone());
        std::thread::spawn(move || link::pty::serve(&pty, DeviceCore::new(config), &stop).unwrap())
    };

    let period = 0.01;
    let commands: Vec<[f64; 4]> = (0..120)
        .map(|i| {
            [
                0.2 * (i as f64 * 0.07).sin(),
                -0.15,
                0.02 * (i as f64 * 0.1).cos(),
                1.0,
            ]
        })
        .collect();
    let never = AtomicBool::new(false);
    let over_pty = SerialRig::open(&port)
        .unwrap()
        .record(&commands, period, &never, &mut |_| {})
        .unwrap();
    let in_process = SimulatedRig::simulated(config, SimClock::Virtual)
        .unwrap()
        .record(&commands, period, &never, &mut |_| {})
        .unwrap();
    stop.store(true, Ordering::SeqCst);
    let stats = server.join().unwrap();
    assert!(stats.frames_in > 120, "{stats:?}");
    assert_eq!(over_pty.commands, in_process.commands);
    // Bit for bit: both run the same device code on the same grid.
    assert_eq!(over_pty.positions, in_process.positions);
}
