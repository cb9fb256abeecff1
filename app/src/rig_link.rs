//! The link to the rig: the in-process simulated rig by default, a serial rig with `--port`.
//!
//! The rig is driven from its own control thread at 100 Hz, not from the render loop: a slow
//! frame (software rendering, a shader compile) must not starve the device's 100 ms watchdog,
//! and a frozen UI must not leave a stale command in force. The thread sends zero velocity
//! when the UI's command is older than [`STALE_COMMAND`].

use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use bevy::prelude::*;
use hardware::board::HOME;
use hardware::device::DeviceConfig;
use hardware::joints::JointVector;
use hardware::protocol::Mode;
use hardware::rig::{Rig, RigClient, RigState, SerialRig, SimClock};

use crate::StationArgs;

const CONTROL_PERIOD: Duration = Duration::from_millis(10);
const STALE_COMMAND: Duration = Duration::from_millis(100);

#[derive(Default)]
struct Shared {
    command: Option<(JointVector, Instant)>,
    state: Option<RigState>,
    error: Option<String>,
    stop: bool,
}

/// The control thread's mailbox. Dropping it stops the thread, which leaves the rig idle.
#[derive(Resource)]
pub struct RigLink {
    shared: Arc<Mutex<Shared>>,
    pub description: String,
}

impl RigLink {
    /// Starts the control thread over an open rig.
    pub fn start(mut rig: Box<dyn Rig>, description: String) -> Self {
        let shared = Arc::new(Mutex::new(Shared::default()));
        let worker = shared.clone();
        std::thread::Builder::new()
            .name("rig-control".into())
            .spawn(move || {
                if let Err(e) = rig.set_mode(Mode::Follow) {
                    worker.lock().expect("rig link").error = Some(e.to_string());
                }
                loop {
                    let started = Instant::now();
                    let command = {
                        let s = worker.lock().expect("rig link");
                        if s.stop {
                            break;
                        }
                        s.command
                    };
                    let u = match command {
                        Some((u, at)) if at.elapsed() < STALE_COMMAND => u,
                        _ => [0.0; 4],
                    };
                    let result = rig.command_velocity(u).and_then(|_| rig.poll());
                    {
                        let mut s = worker.lock().expect("rig link");
                        match result {
                            Ok(state) => {
                                s.state = Some(state);
                                s.error = None;
                            }
                            Err(e) => s.error = Some(e.to_string()),
                        }
                    }
                    std::thread::sleep(CONTROL_PERIOD.saturating_sub(started.elapsed()));
                }
                let _ = rig.set_mode(Mode::Idle);
            })
            .expect("spawning the rig control thread");
        RigLink {
            shared,
            description,
        }
    }

    pub fn command(&self, u: JointVector) {
        self.shared.lock().expect("rig link").command = Some((u, Instant::now()));
    }

    pub fn latest(&self) -> (Option<RigState>, Option<String>) {
        let s = self.shared.lock().expect("rig link");
        (s.state, s.error.clone())
    }
}

impl Drop for RigLink {
    fn drop(&mut self) {
        if let Ok(mut s) = self.shared.lock() {
            s.stop = true;
        }
    }
}

/// The rig's last measured pose and a line saying how the link is.
#[derive(Resource, Debug, Clone)]
pub struct RigPose {
    pub q: JointVector,
    pub status: String,
}

impl Default for RigPose {
    fn default() -> Self {
        RigPose {
            q: HOME,
            status: "not connected".into(),
        }
    }
}

pub(super) fn plugin(app: &mut App) {
    app.init_resource::<RigPose>()
        .add_systems(Startup, connect)
        .add_systems(Update, (send_hand_command, read_state).chain());
}

fn connect(mut commands: Commands, args: Res<StationArgs>, mut pose: ResMut<RigPose>) {
    let opened: Result<(Box<dyn Rig>, String), String> = match &args.port {
        Some(port) => SerialRig::open(port)
            .map(|r| (Box::new(r) as Box<dyn Rig>, format!("rig on {port}")))
            .map_err(|e| e.to_string()),
        None => RigClient::simulated(DeviceConfig::default(), SimClock::RealTime)
            .map(|r| (Box::new(r) as Box<dyn Rig>, "simulated rig".to_string()))
            .map_err(|e| e.to_string()),
    };
    match opened {
        Ok((rig, description)) => {
            pose.status = format!("{description}: connecting");
            commands.insert_resource(RigLink::start(rig, description));
        }
        Err(e) => pose.status = format!("no rig: {e}"),
    }
}

/// Arrow keys tilt the tool, W/S insert and withdraw, Q/E roll: the hand on the simulated rig.
fn keyboard_command(keys: &ButtonInput<KeyCode>) -> JointVector {
    let axis =
        |pos: KeyCode, neg: KeyCode| (keys.pressed(pos) as i32 - keys.pressed(neg) as i32) as f64;
    [
        0.25 * axis(KeyCode::ArrowUp, KeyCode::ArrowDown),
        0.25 * axis(KeyCode::ArrowLeft, KeyCode::ArrowRight),
        0.03 * axis(KeyCode::KeyS, KeyCode::KeyW),
        1.0 * axis(KeyCode::KeyE, KeyCode::KeyQ),
    ]
}

fn send_hand_command(link: Option<Res<RigLink>>, keys: Res<ButtonInput<KeyCode>>) {
    if let Some(link) = link {
        link.command(keyboard_command(&keys));
    }
}

fn read_state(link: Option<Res<RigLink>>, mut pose: ResMut<RigPose>) {
    let Some(link) = link else { return };
    let (state, error) = link.latest();
    let status = match (state, error) {
        (_, Some(e)) => format!("{}: {e}", link.description),
        (None, None) => format!("{}: connecting", link.description),
        (Some(state), None) => {
            pose.q = state.q;
            let faults = state.faults();
            if faults.is_empty() {
                format!("{}: {}", link.description, state.mode.name())
            } else {
                let why: Vec<&str> = faults.iter().map(|f| f.describe()).collect();
                format!("{}: stopped ({})", link.description, why.join("; "))
            }
        }
    };
    if pose.status != status {
        pose.status = status;
    }
}
