//! The link to the rig: the in-process simulated rig by default, a serial rig when chosen.
//!
//! The rig is driven from its own control thread at 100 Hz, not from the render loop: a slow
//! frame (software rendering, a shader compile) must not starve the device's 100 ms watchdog,
//! and a frozen UI must not leave a stale command in force. The thread sends zero velocity
//! when the UI's hand command is older than [`STALE_COMMAND`].
//!
//! The ECS side talks to the thread through a mailbox: the hand command, requests (upload and
//! replay a trajectory, emergency stop, clear faults), and back every new sample (with the
//! instant it arrived, to measure the delay to the live score), the rig's events and the
//! link's health. A lost link is reported at once and retried every second; nothing waits
//! on the rig in the ECS.

use std::collections::VecDeque;
use std::sync::{Arc, Mutex, TryLockError};
use std::time::{Duration, Instant};

use bevy::prelude::*;
use link::device::DeviceConfig;
use link::protocol::{Mode, ReplayAction, ReplayEventKind};
use link::rig::{Rig, RigClient, RigEvent, RigState, SerialRig, SimClock};
use twin::board::HOME;
use twin::joints::JointVector;
use twin::trajectory::Trajectory;

use crate::config::{RigChoice, StationConfig};

const CONTROL_PERIOD: Duration = Duration::from_millis(10);
const STALE_COMMAND: Duration = Duration::from_millis(100);
const RECONNECT_EVERY: Duration = Duration::from_secs(1);
/// A rig that has sent no telemetry for this long is treated as lost (it reports at 100 Hz).
const SILENT_AFTER: Duration = Duration::from_millis(300);
/// The status line warns when a recent control period exceeds this (2.5 periods), well
/// before the device's 100 ms watchdog would trip...
const LATE_PERIOD_MS: f64 = 25.0;
/// ...or when the newest telemetry sample is older than this.
const STALE_TELEMETRY_MS: f64 = 50.0;
/// Periods the status line judges by (2 s).
const RECENT_PERIODS: usize = 200;

/// How well the control loop keeps its 10 ms period: every period since the link opened, as
/// a histogram (0.1 ms bins to 200 ms, the last bin above), and the most recent ones.
///
/// A period is the loop's own work, then a sleep to the period's end, then however late the
/// OS woke the thread. The longest work and the latest wake-up are kept apart, because they
/// have different cures: slow work is the loop's own (a lock, a blocking call), a late
/// wake-up is the computer's (the thread was not scheduled, or the whole machine paused).
#[derive(Debug)]
pub struct ControlTiming {
    count: u64,
    sum_ms: f64,
    max_ms: f64,
    max_work_ms: f64,
    max_late_wake_ms: f64,
    histogram: Vec<u32>,
    recent: VecDeque<f64>,
}

impl Default for ControlTiming {
    fn default() -> Self {
        ControlTiming {
            count: 0,
            sum_ms: 0.0,
            max_ms: 0.0,
            max_work_ms: 0.0,
            max_late_wake_ms: 0.0,
            histogram: vec![0; 2001],
            recent: VecDeque::with_capacity(RECENT_PERIODS),
        }
    }
}

impl Clone for ControlTiming {
    fn clone(&self) -> Self {
        let mut copy = ControlTiming::default();
        copy.clone_from(self);
        copy
    }

    /// Into the buffers already there: the control loop hands its timing over every period
    /// and allocates nothing to do so.
    fn clone_from(&mut self, source: &Self) {
        self.count = source.count;
        self.sum_ms = source.sum_ms;
        self.max_ms = source.max_ms;
        self.max_work_ms = source.max_work_ms;
        self.max_late_wake_ms = source.max_late_wake_ms;
        self.histogram.clone_from(&source.histogram);
        self.recent.clone_from(&source.recent);
    }
}

impl ControlTiming {
    /// One period, the work done in it and how late the sleep that ended it returned.
    fn record(&mut self, period: Duration, work: Duration, late_wake: Duration) {
        let ms = period.as_secs_f64() * 1000.0;
        self.max_work_ms = self.max_work_ms.max(work.as_secs_f64() * 1000.0);
        self.max_late_wake_ms = self.max_late_wake_ms.max(late_wake.as_secs_f64() * 1000.0);
        self.count += 1;
        self.sum_ms += ms;
        self.max_ms = self.max_ms.max(ms);
        let bin = ((ms * 10.0) as usize).min(self.histogram.len() - 1);
        self.histogram[bin] += 1;
        if self.recent.len() == RECENT_PERIODS {
            self.recent.pop_front();
        }
        self.recent.push_back(ms);
    }

    /// Periods measured.
    pub fn count(&self) -> u64 {
        self.count
    }

    pub fn mean_ms(&self) -> f64 {
        self.sum_ms / self.count.max(1) as f64
    }

    /// The 99th percentile, to the histogram's 0.1 ms (the upper edge of its bin).
    pub fn p99_ms(&self) -> f64 {
        let want = (self.count as f64 * 0.99).ceil() as u64;
        let mut seen = 0u64;
        for (i, n) in self.histogram.iter().enumerate() {
            seen += *n as u64;
            if seen >= want.max(1) {
                return ((i + 1) as f64 / 10.0).min(self.max_ms);
            }
        }
        self.max_ms
    }

    pub fn max_ms(&self) -> f64 {
        self.max_ms
    }

    /// The longest the loop's own work took in one period (its requests, the rig's I/O).
    pub fn max_work_ms(&self) -> f64 {
        self.max_work_ms
    }

    /// The latest the thread woke after its sleep: the time the OS did not run it.
    pub fn max_late_wake_ms(&self) -> f64 {
        self.max_late_wake_ms
    }

    /// The longest of the last 2 s of periods.
    pub fn recent_max_ms(&self) -> f64 {
        self.recent.iter().copied().fold(0.0, f64::max)
    }
}

/// What the ECS asks of the rig besides the hand command.
#[derive(Clone, Debug)]
pub enum RigRequest {
    /// Upload and replay (slow approach to its start first, on the device).
    Replay {
        trajectory: Trajectory,
        free_joints: u8,
    },
    StopReplay,
    EmergencyStop,
    ClearFaults,
    /// Play `commands` on the device's sample grid and measure (the workbench's excitation);
    /// the control loop is the recorder's while it runs.
    Record {
        commands: Vec<JointVector>,
        period: f64,
    },
    /// The safety self-check: the control loop goes silent for [`WATCHDOG_CHECK_SILENCE`]; the
    /// device's watchdog must stop the rig (a watchdog fault), which Clear faults lifts.
    CheckWatchdog,
}

/// How long [`RigRequest::CheckWatchdog`] keeps the loop silent: past the device's 100 ms.
pub const WATCHDOG_CHECK_SILENCE: Duration = Duration::from_millis(150);

/// One sample as it arrived from the rig.
#[derive(Clone, Copy, Debug)]
pub struct Sample {
    pub state: RigState,
    pub arrived: Instant,
}

#[derive(Default)]
struct Mailbox {
    command: Option<(JointVector, Instant)>,
    requests: Vec<RigRequest>,
    samples: Vec<Sample>,
    events: Vec<RigEvent>,
    error: Option<String>,
    connected: bool,
    replaying: bool,
    recorded: Option<Result<twin::measurement::Measurement, String>>,
    stop: bool,
    timing: ControlTiming,
    /// What priority the control thread got, in words.
    priority: String,
}

/// Opens a rig; called by the thread at start and on every reconnect.
pub type Opener = Box<dyn FnMut() -> Result<Box<dyn Rig>, String> + Send>;

/// The control thread's mailbox. Dropping it stops the thread, which leaves the rig idle.
#[derive(Resource)]
pub struct RigLink {
    mailbox: Arc<Mutex<Mailbox>>,
    pub description: String,
}

fn run_requests(
    rig: &mut dyn Rig,
    requests: Vec<RigRequest>,
    replaying: &mut bool,
    recorded: &mut Option<Result<twin::measurement::Measurement, String>>,
) -> Result<(), String> {
    for r in requests {
        match r {
            RigRequest::Replay {
                trajectory,
                free_joints,
            } => {
                rig.clear_faults().map_err(|e| e.to_string())?;
                rig.upload_trajectory(&trajectory)
                    .map_err(|e| e.to_string())?;
                rig.replay(ReplayAction::Start, free_joints)
                    .map_err(|e| e.to_string())?;
                *replaying = true;
            }
            RigRequest::StopReplay => {
                rig.replay(ReplayAction::Stop, 0)
                    .map_err(|e| e.to_string())?;
                *replaying = false;
                rig.set_mode(Mode::Follow).map_err(|e| e.to_string())?;
            }
            RigRequest::EmergencyStop => {
                rig.emergency_stop().map_err(|e| e.to_string())?;
                *replaying = false;
            }
            RigRequest::ClearFaults => {
                rig.clear_faults().map_err(|e| e.to_string())?;
                rig.set_mode(Mode::Follow).map_err(|e| e.to_string())?;
            }
            RigRequest::CheckWatchdog => {
                std::thread::sleep(WATCHDOG_CHECK_SILENCE);
                rig.poll().map_err(|e| e.to_string())?;
            }
            RigRequest::Record { commands, period } => {
                let cancel = std::sync::atomic::AtomicBool::new(false);
                *recorded = Some(
                    rig.record(&commands, period, &cancel, &mut |_| {})
                        .map_err(|e| e.to_string()),
                );
                rig.set_mode(Mode::Follow).map_err(|e| e.to_string())?;
            }
        }
    }
    Ok(())
}

impl RigLink {
    /// Starts the control thread; `open` is called again after a lost link.
    pub fn start(open: Opener, description: String) -> Self {
        let mailbox = Arc::new(Mutex::new(Mailbox::default()));
        let worker = mailbox.clone();
        std::thread::Builder::new()
            .name("rig-control".into())
            .spawn(move || control_loop(open, &worker))
            .expect("spawning the rig control thread");
        RigLink {
            mailbox,
            description,
        }
    }

    /// The hand's velocity command (the simulated rig's "hand"; ignored while replaying).
    pub fn command(&self, u: JointVector) {
        self.mailbox.lock().expect("rig link").command = Some((u, Instant::now()));
    }

    pub fn request(&self, r: RigRequest) {
        self.mailbox.lock().expect("rig link").requests.push(r);
    }

    /// The result of a [`RigRequest::Record`], once.
    pub fn take_recording(&self) -> Option<Result<twin::measurement::Measurement, String>> {
        self.mailbox.lock().expect("rig link").recorded.take()
    }

    /// Samples, events and the link's error since the last call.
    fn drain(&self) -> (Vec<Sample>, Vec<RigEvent>, Option<String>, bool, bool) {
        let mut m = self.mailbox.lock().expect("rig link");
        (
            std::mem::take(&mut m.samples),
            std::mem::take(&mut m.events),
            m.error.clone(),
            m.connected,
            m.replaying,
        )
    }

    /// The longest control period of the last 2 s and the p99 so far, ms.
    pub fn lateness(&self) -> (f64, f64) {
        let m = self.mailbox.lock().expect("rig link");
        (m.timing.recent_max_ms(), m.timing.p99_ms())
    }

    /// The control loop's periods so far, and what priority its thread got.
    pub fn control(&self) -> (ControlTiming, String) {
        let m = self.mailbox.lock().expect("rig link");
        (m.timing.clone(), m.priority.clone())
    }
}

/// What the control thread found for the ECS, kept on the thread until it can hand it over.
#[derive(Default)]
struct Findings {
    samples: Vec<Sample>,
    events: Vec<RigEvent>,
    recorded: Option<Result<twin::measurement::Measurement, String>>,
    error: Option<String>,
    connected: bool,
    replaying: bool,
    timing: ControlTiming,
}

impl Findings {
    /// Moves what is new into the mailbox; the link's state and the timing overwrite.
    fn hand_over(&mut self, m: &mut Mailbox) {
        m.samples.append(&mut self.samples);
        m.events.append(&mut self.events);
        if let Some(r) = self.recorded.take() {
            m.recorded = Some(r);
        }
        m.error.clone_from(&self.error);
        m.connected = self.connected;
        m.replaying = self.replaying;
        m.timing.clone_from(&self.timing);
    }
}

/// The control thread: 100 Hz, the rig's I/O, the UI's requests.
///
/// The loop never waits for the mailbox: the ECS's threads run at normal priority on a
/// computer that may be saturated, and one of them preempted while it holds the lock would
/// hold the loop too (a priority inversion). So the loop only takes the lock when it is free
/// (`try_lock`); when it is not, the last command stays in force (it carries its own age, see
/// [`STALE_COMMAND`]), requests wait one period, and what the loop found waits on the thread.
fn control_loop(mut open: Opener, mailbox: &Mutex<Mailbox>) {
    let priority = crate::priority::raise_control_thread();
    if let Ok(mut m) = mailbox.lock() {
        m.priority = priority;
    }
    let mut rig: Option<Box<dyn Rig>> = None;
    let mut found = Findings::default();
    let mut command: Option<(JointVector, Instant)> = None;
    let mut last_attempt: Option<Instant> = None;
    let mut last_time_ms = None;
    let mut last_heard = Instant::now();
    // The start of the last iteration whose period counts (none after a recording, which
    // holds the loop on purpose, or a reconnect attempt).
    let mut last_start: Option<Instant> = None;
    // The last period's work and how late its sleep returned.
    let (mut last_work, mut last_late_wake) = (Duration::ZERO, Duration::ZERO);
    loop {
        let started = Instant::now();
        if let Some(prev) = last_start {
            found
                .timing
                .record(started - prev, last_work, last_late_wake);
        }
        let mut requests = Vec::new();
        match mailbox.try_lock() {
            Ok(mut m) => {
                if m.stop {
                    break;
                }
                command = m.command;
                requests = std::mem::take(&mut m.requests);
                found.hand_over(&mut m);
            }
            Err(TryLockError::WouldBlock) => {}
            // The ECS panicked while holding the mailbox: the station is going down.
            Err(TryLockError::Poisoned(_)) => break,
        }
        let holds_the_loop = requests
            .iter()
            .any(|r| matches!(r, RigRequest::Record { .. } | RigRequest::CheckWatchdog));
        last_start = (!holds_the_loop && rig.is_some()).then_some(started);
        if rig.is_none() && last_attempt.is_none_or(|t| t.elapsed() >= RECONNECT_EVERY) {
            last_attempt = Some(Instant::now());
            match open().and_then(|mut r| {
                r.set_mode(Mode::Follow).map_err(|e| e.to_string())?;
                Ok(r)
            }) {
                Ok(r) => {
                    rig = Some(r);
                    last_heard = Instant::now();
                    // A new link's clock starts anew.
                    last_time_ms = None;
                    found.error = None;
                    found.connected = true;
                }
                Err(e) => {
                    found.error = Some(e);
                    found.connected = false;
                }
            }
        }
        if let Some(r) = rig.as_mut() {
            let mut recorded = None;
            let result = run_requests(r.as_mut(), requests, &mut found.replaying, &mut recorded)
                .and_then(|_| {
                    // A recording holds the loop for its whole length.
                    if recorded.is_none() && last_heard.elapsed() > SILENT_AFTER {
                        return Err(format!(
                            "the rig has sent nothing for {} ms (unplugged or switched off?)",
                            last_heard.elapsed().as_millis()
                        ));
                    }
                    if found.replaying {
                        r.heartbeat().map_err(|e| e.to_string())?;
                    } else {
                        let u = match command {
                            Some((u, at)) if at.elapsed() < STALE_COMMAND => u,
                            _ => [0.0; 4],
                        };
                        r.command_velocity(u).map_err(|e| e.to_string())?;
                    }
                    r.poll().map_err(|e| e.to_string())
                });
            let events = r.take_events();
            for e in &events {
                if let RigEvent::Replay {
                    event: ReplayEventKind::Finished | ReplayEventKind::Stopped,
                    ..
                } = e
                {
                    found.replaying = false;
                    let _ = r.set_mode(Mode::Follow);
                }
            }
            found.events.extend(events);
            if recorded.is_some() {
                found.recorded = recorded;
            }
            match result {
                Ok(_) => {
                    let arrived = Instant::now();
                    let telemetry = r.take_telemetry();
                    if !telemetry.is_empty() {
                        last_heard = arrived;
                    }
                    for state in telemetry {
                        if last_time_ms.is_none_or(|t| state.time_ms > t) {
                            last_time_ms = Some(state.time_ms);
                            found.samples.push(Sample { state, arrived });
                        }
                    }
                    found.error = None;
                }
                Err(e) => {
                    // The link is gone: say so now, reconnect in a second.
                    found.error = Some(e);
                    found.connected = false;
                    rig = None;
                    found.replaying = false;
                }
            }
        }
        // Hand over at once what this period found, if the mailbox is free.
        if let Ok(mut m) = mailbox.try_lock() {
            found.hand_over(&mut m);
        }
        last_work = started.elapsed();
        let wake_at = started + CONTROL_PERIOD.max(last_work);
        std::thread::sleep(wake_at.saturating_duration_since(Instant::now()));
        last_late_wake = Instant::now().saturating_duration_since(wake_at);
    }
    if let Some(mut r) = rig {
        let _ = r.set_mode(Mode::Idle);
    }
}

impl Drop for RigLink {
    fn drop(&mut self) {
        if let Ok(mut m) = self.mailbox.lock() {
            m.stop = true;
        }
    }
}

/// The rig as the rest of the station sees it, updated once per frame.
#[derive(Resource, Debug, Clone)]
pub struct RigStatus {
    /// The last measured joints.
    pub q: JointVector,
    pub state: Option<RigState>,
    pub connected: bool,
    pub replaying: bool,
    /// The link's problem, if any (shown at once, in words).
    pub error: Option<String>,
    pub line: String,
    /// Watchdog faults the rig reported, and every fault's description, since the start.
    pub watchdog_trips: u32,
    pub faults_seen: Vec<String>,
    /// Age of the newest telemetry sample when the frame read the rig, ms.
    pub telemetry_age_ms: f64,
}

impl Default for RigStatus {
    fn default() -> Self {
        RigStatus {
            q: HOME,
            state: None,
            connected: false,
            replaying: false,
            error: None,
            line: "rig: not connected".into(),
            watchdog_trips: 0,
            faults_seen: Vec::new(),
            telemetry_age_ms: 0.0,
        }
    }
}

/// This frame's new samples, in order.
#[derive(Message, Clone, Debug)]
pub struct RigSample(pub Sample);

/// This frame's rig events (faults, replay progress).
#[derive(Message, Clone, Debug)]
pub struct RigNotice(pub RigEvent);

/// The link went down (once per loss).
#[derive(Message, Clone, Debug)]
pub struct LinkLost(pub String);

/// Reads the rig into the ECS; everything that reacts to samples runs after it.
#[derive(SystemSet, Debug, Clone, PartialEq, Eq, Hash)]
pub struct ReadRig;

pub(crate) fn plugin(app: &mut App) {
    app.init_resource::<RigStatus>()
        .add_message::<RigSample>()
        .add_message::<RigNotice>()
        .add_message::<LinkLost>()
        .add_systems(Startup, connect)
        .add_systems(PreUpdate, read_rig.in_set(ReadRig));
}

/// Opens the rig the settings choose.
pub fn opener(choice: &RigChoice) -> (Opener, String) {
    match choice.clone() {
        RigChoice::Simulated => (
            Box::new(|| {
                RigClient::simulated(DeviceConfig::default(), SimClock::RealTime)
                    .map(|r| Box::new(r) as Box<dyn Rig>)
                    .map_err(|e| e.to_string())
            }),
            "simulated rig".to_string(),
        ),
        RigChoice::Serial { port } => {
            let description = format!("rig on {port}");
            (
                Box::new(move || {
                    SerialRig::open(&port)
                        .map(|r| Box::new(r) as Box<dyn Rig>)
                        .map_err(|e| e.to_string())
                }),
                description,
            )
        }
    }
}

fn connect(mut commands: Commands, config: Res<StationConfig>, existing: Option<Res<RigLink>>) {
    if existing.is_some() {
        return; // A test (or the caller) supplied its own link.
    }
    let (open, description) = opener(&config.rig);
    commands.insert_resource(RigLink::start(open, description));
}

fn read_rig(
    mut last_sample: Local<Option<Instant>>,
    link: Option<Res<RigLink>>,
    mut status: ResMut<RigStatus>,
    mut samples: MessageWriter<RigSample>,
    mut notices: MessageWriter<RigNotice>,
    mut lost: MessageWriter<LinkLost>,
) {
    let Some(link) = link else { return };
    let (new, events, error, connected, replaying) = link.drain();
    if status.connected && !connected {
        lost.write(LinkLost(
            error.clone().unwrap_or_else(|| "link lost".into()),
        ));
    }
    let newest = new.last().map(|s| s.arrived);
    for s in new {
        status.q = s.state.q;
        status.state = Some(s.state);
        samples.write(RigSample(s));
    }
    for e in events {
        if let RigEvent::Fault { code, .. } = &e {
            if *code == link::protocol::FaultCode::Watchdog {
                status.watchdog_trips += 1;
            }
            status.faults_seen.push(code.describe().to_string());
        }
        notices.write(RigNotice(e));
    }
    if let Some(at) = newest {
        *last_sample = Some(at);
    }
    status.telemetry_age_ms = last_sample.map_or(0.0, |at| at.elapsed().as_secs_f64() * 1000.0);
    // Every frame: the two numbers the status line needs, not a copy of the histogram.
    let (recent_max_ms, p99_ms) = link.lateness();
    status.connected = connected;
    status.replaying = replaying;
    status.error = error.clone();
    let line = match (&error, &status.state) {
        (Some(e), _) => format!("{}: {e}", link.description),
        (None, None) => format!("{}: connecting", link.description),
        (None, Some(state)) => {
            let faults = state.faults();
            if faults.is_empty() {
                format!("{}: {}", link.description, state.mode.name())
            } else {
                let why: Vec<&str> = faults.iter().map(|f| f.describe()).collect();
                format!("{}: stopped ({})", link.description, why.join("; "))
            }
        }
    };
    // A loop that runs late is said before the watchdog trips.
    let mut late = Vec::new();
    if recent_max_ms > LATE_PERIOD_MS {
        late.push(format!(
            "control loop late (a period of {:.0} ms in the last 2 s, p99 {:.1} ms)",
            recent_max_ms, p99_ms
        ));
    }
    if connected && status.telemetry_age_ms > STALE_TELEMETRY_MS {
        late.push(format!("telemetry {:.0} ms old", status.telemetry_age_ms));
    }
    let line = if late.is_empty() {
        line
    } else {
        format!("{line}; {}", late.join("; "))
    };
    if status.line != line {
        status.line = line;
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// An ECS thread that holds the mailbox (on a busy computer, one preempted in the middle
    /// of a frame's read) does not hold the control loop: it keeps its period, the device
    /// keeps hearing the host, and what it measured meanwhile arrives afterwards.
    #[test]
    fn the_loop_keeps_its_period_while_the_ecs_holds_the_mailbox() {
        let (open, description) = opener(&RigChoice::Simulated);
        let link = RigLink::start(open, description);
        let settled = Instant::now() + Duration::from_millis(400);
        while Instant::now() < settled {
            let _ = link.drain();
            std::thread::sleep(Duration::from_millis(10));
        }
        let hold = Duration::from_millis(250);
        let held = link.mailbox.lock().unwrap();
        std::thread::sleep(hold);
        drop(held);
        std::thread::sleep(Duration::from_millis(100));
        let (samples, events, error, connected, _) = link.drain();
        assert!(connected, "{error:?}");
        let watchdog = events.iter().any(|e| {
            matches!(e, RigEvent::Fault { code, .. } if *code == link::protocol::FaultCode::Watchdog)
        });
        assert!(!watchdog, "the device stopped hearing the host: {events:?}");
        // Telemetry kept coming at 100 Hz through the hold, in the device's own clock.
        let times: Vec<u32> = samples.iter().map(|s| s.state.time_ms).collect();
        let span = times.last().unwrap() - times.first().unwrap();
        assert!(span as u128 >= hold.as_millis(), "{times:?}");
        let largest_gap = times.windows(2).map(|w| w[1] - w[0]).max().unwrap();
        assert!(largest_gap < 100, "{times:?}");
        let (timing, _) = link.control();
        assert!(
            timing.max_ms() < hold.as_secs_f64() * 1000.0,
            "{}",
            timing.max_ms()
        );
    }
}
