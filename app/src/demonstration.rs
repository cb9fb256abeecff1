//! Demonstration: the GAIL generator's trajectory for the chosen target, played by a
//! translucent ghost tool in the scene while the rig replays the same trajectory (the device
//! approaches its start slowly first, per the safety rules) and the trainee holds the handle.
//! The ghost starts when the rig reports that it is playing (or at once without a rig); play,
//! pause, step, speed and loop act on the ghost.

use bevy::prelude::*;
use learning::env::EnvConfig;
use learning::imitation::{Condition, rollout};
use link::protocol::ReplayEventKind;
use link::rig::RigEvent;
use twin::board::TargetId;
use twin::joints::JointVector;
use twin::trajectory::Trajectory;

use crate::models::Models;
use crate::rig_link::{ReadRig, RigLink, RigNotice, RigRequest, RigStatus};

#[derive(Message, Clone, Debug)]
pub struct StartDemonstration(pub TargetId);

#[derive(Message, Clone, Debug)]
pub enum DemoControl {
    Play,
    Pause,
    /// Move the ghost by this many seconds (paused).
    Step(f64),
    Speed(f64),
    Loop(bool),
    /// End the demonstration (and stop the rig's replay).
    Stop,
}

#[derive(Resource, Clone, Debug)]
pub struct Demonstration {
    pub target: TargetId,
    pub trajectory: Trajectory,
    /// Ghost time, seconds into the trajectory.
    pub t: f64,
    pub playing: bool,
    pub speed: f64,
    pub looping: bool,
    /// Waiting for the rig to finish its approach.
    pub waiting_for_rig: bool,
}

impl Demonstration {
    /// The ghost's joints now.
    pub fn pose(&self) -> JointVector {
        self.trajectory.sample(self.t)
    }

    pub fn advance(&mut self, dt: f64) {
        if !self.playing {
            return;
        }
        self.t += dt * self.speed;
        let end = self.trajectory.duration();
        if self.t >= end {
            if self.looping {
                self.t %= end.max(1e-9);
            } else {
                self.t = end;
                self.playing = false;
            }
        }
    }
}

/// Why the last demonstration request could not start.
#[derive(Resource, Default, Clone, Debug)]
pub struct DemoProblem(pub Option<String>);

pub(crate) fn plugin(app: &mut App) {
    app.add_message::<StartDemonstration>()
        .add_message::<DemoControl>()
        .init_resource::<DemoProblem>()
        .add_systems(
            PreUpdate,
            (start_demonstration, follow_rig_replay, control)
                .chain()
                .after(ReadRig),
        )
        .add_systems(Update, advance);
}

/// The generator's trajectory for `target` on the twin (nominal dynamics, mean action).
pub fn demonstration_trajectory(models: &Models, target: TargetId) -> Result<Trajectory, String> {
    let bundle = models.bundle.as_ref().ok_or_else(|| {
        models
            .problem
            .clone()
            .unwrap_or_else(|| "no model bundle".into())
    })?;
    let agent = bundle
        .generators
        .get(&target)
        .ok_or_else(|| format!("the bundle has no demonstration for {target}"))?;
    let model = match &bundle.manifest.model_file {
        Some(p) => twin::model_file::load_model(std::path::Path::new(p))
            .map_err(|e| format!("the bundle's model file: {e}"))?,
        None => twin::true_model::default_true_model(),
    };
    let env = EnvConfig::nominal(model, target);
    Ok(rollout(&env, agent, Condition::Nominal).to_trajectory())
}

fn start_demonstration(
    mut commands: Commands,
    mut starts: MessageReader<StartDemonstration>,
    models: Res<Models>,
    link: Option<Res<RigLink>>,
    status: Res<RigStatus>,
    mut problem: ResMut<DemoProblem>,
) {
    let Some(StartDemonstration(target)) = starts.read().last().cloned() else {
        return;
    };
    match demonstration_trajectory(&models, target) {
        Ok(trajectory) => {
            let with_rig = link.is_some() && status.connected;
            if let Some(link) = &link {
                link.request(RigRequest::Replay {
                    trajectory: trajectory.clone(),
                    free_joints: 0,
                });
            }
            problem.0 = None;
            commands.insert_resource(Demonstration {
                target,
                trajectory,
                t: 0.0,
                playing: !with_rig,
                speed: 1.0,
                looping: false,
                waiting_for_rig: with_rig,
            });
        }
        Err(why) => problem.0 = Some(why),
    }
}

fn follow_rig_replay(demo: Option<ResMut<Demonstration>>, mut notices: MessageReader<RigNotice>) {
    let Some(mut demo) = demo else {
        notices.clear();
        return;
    };
    for RigNotice(e) in notices.read() {
        if let RigEvent::Replay { event, .. } = e {
            match event {
                ReplayEventKind::Playing if demo.waiting_for_rig => {
                    demo.waiting_for_rig = false;
                    demo.playing = true;
                    demo.t = 0.0;
                }
                ReplayEventKind::Stopped => demo.waiting_for_rig = false,
                _ => {}
            }
        }
    }
}

fn control(
    mut commands: Commands,
    demo: Option<ResMut<Demonstration>>,
    mut controls: MessageReader<DemoControl>,
    link: Option<Res<RigLink>>,
) {
    let Some(mut demo) = demo else {
        controls.clear();
        return;
    };
    for c in controls.read() {
        match c {
            DemoControl::Play => demo.playing = true,
            DemoControl::Pause => demo.playing = false,
            DemoControl::Step(dt) => {
                demo.playing = false;
                demo.t = (demo.t + dt).clamp(0.0, demo.trajectory.duration());
            }
            DemoControl::Speed(s) => demo.speed = s.clamp(0.1, 4.0),
            DemoControl::Loop(l) => demo.looping = *l,
            DemoControl::Stop => {
                if let Some(link) = &link {
                    link.request(RigRequest::StopReplay);
                }
                commands.remove_resource::<Demonstration>();
                return;
            }
        }
    }
}

fn advance(time: Res<Time>, demo: Option<ResMut<Demonstration>>) {
    if let Some(mut demo) = demo {
        demo.advance(time.delta_secs_f64());
    }
}
