//! DDPG's arithmetic written out for its nets, without a tensor library: the actor
//! (21→256 ReLU→4, then tanh), the critic `Q(s, a)` (21 + 4→256 ReLU→1), their target copies,
//! the critic's squared TD error and the actor's `−Q(s, μ(s))` with their gradients by hand,
//! and Adam, each as [`crate::ddpg`]'s tensor form (its `Actor` and `Critic`) asks burn for
//! them. [`crate::ddpg::train`] runs every action and gradient step on these.
//!
//! Why: DDPG takes a gradient step per four transitions (15 000 steps in a 1500-episode run),
//! and through burn each step cost more than a whole PPO update: the same overhead
//! [`crate::ppo_pass`] removed from PPO (fresh tensors, graph bookkeeping) on five forward and
//! two backward passes of a 64-sample minibatch. The kernels are [`crate::dense`]'s; the tests
//! below check the forward pass, both losses, both gradients and Adam against burn to
//! rounding (burn's step is [`crate::ddpg::TensorStep`]), and the AVX2 build against the
//! portable one bit for bit; `train bench --ddpg` times both.

use burn::module::Param;

use crate::ddpg::{Actor, Critic};
use crate::dense::{self, LANES, OutputGradients, TILE, TILES, backward_layers, lane_sum, tile_at};
use crate::env::{ACT_DIM, OBS_DIM};
use crate::nets::{HIDDEN, to_vec, vector};

/// The critic's input: the observation, then the action.
pub const CRITIC_IN: usize = OBS_DIM + ACT_DIM;

/// A net's four parameter tensors (hidden weight and bias, output weight and bias), flat, in
/// burn's layouts, for the loops that treat them alike.
pub trait Tensors: Sized {
    fn zeros() -> Self;
    fn tensors_mut(&mut self) -> [&mut Vec<f32>; 4];
}

/// The actor's weights. Its policy net's `log_std` is not among them: DDPG's actor is
/// deterministic, so that tensor takes no part and no gradient (burn's optimiser skips it too).
#[derive(Clone, Debug, PartialEq)]
pub struct ActorWeights {
    pub hidden_w: Vec<f32>,
    pub hidden_b: Vec<f32>,
    pub mean_w: Vec<f32>,
    pub mean_b: Vec<f32>,
}

/// The critic's weights.
#[derive(Clone, Debug, PartialEq)]
pub struct CriticWeights {
    pub hidden_w: Vec<f32>,
    pub hidden_b: Vec<f32>,
    pub out_w: Vec<f32>,
    pub out_b: Vec<f32>,
}

fn bias(l: &burn::nn::Linear) -> Vec<f32> {
    to_vec(l.bias.as_ref().expect("a bias").val())
}

/// `l` with weight `w` (`rows` inputs) and bias `b`, on `l`'s device.
fn set_linear(l: &mut burn::nn::Linear, w: &[f32], b: &[f32], rows: usize) {
    let device = l.weight.val().device();
    l.weight = Param::from_tensor(vector(w, &device).reshape([rows, w.len() / rows]));
    l.bias = Some(Param::from_tensor(vector(b, &device)));
}

impl ActorWeights {
    pub fn of(actor: &Actor) -> Self {
        ActorWeights {
            hidden_w: to_vec(actor.net.hidden.weight.val()),
            hidden_b: bias(&actor.net.hidden),
            mean_w: to_vec(actor.net.mean.weight.val()),
            mean_b: bias(&actor.net.mean),
        }
    }

    /// `actor` with these weights.
    pub fn write_to(&self, actor: &mut Actor) {
        set_linear(
            &mut actor.net.hidden,
            &self.hidden_w,
            &self.hidden_b,
            OBS_DIM,
        );
        set_linear(&mut actor.net.mean, &self.mean_w, &self.mean_b, HIDDEN);
    }
}

impl Tensors for ActorWeights {
    fn zeros() -> Self {
        ActorWeights {
            hidden_w: vec![0.0; OBS_DIM * HIDDEN],
            hidden_b: vec![0.0; HIDDEN],
            mean_w: vec![0.0; HIDDEN * ACT_DIM],
            mean_b: vec![0.0; ACT_DIM],
        }
    }

    fn tensors_mut(&mut self) -> [&mut Vec<f32>; 4] {
        [
            &mut self.hidden_w,
            &mut self.hidden_b,
            &mut self.mean_w,
            &mut self.mean_b,
        ]
    }
}

impl CriticWeights {
    pub fn of(critic: &Critic) -> Self {
        CriticWeights {
            hidden_w: to_vec(critic.net.hidden.weight.val()),
            hidden_b: bias(&critic.net.hidden),
            out_w: to_vec(critic.net.out.weight.val()),
            out_b: bias(&critic.net.out),
        }
    }

    /// `critic` with these weights.
    pub fn write_to(&self, critic: &mut Critic) {
        set_linear(
            &mut critic.net.hidden,
            &self.hidden_w,
            &self.hidden_b,
            CRITIC_IN,
        );
        set_linear(&mut critic.net.out, &self.out_w, &self.out_b, HIDDEN);
    }
}

impl Tensors for CriticWeights {
    fn zeros() -> Self {
        CriticWeights {
            hidden_w: vec![0.0; CRITIC_IN * HIDDEN],
            hidden_b: vec![0.0; HIDDEN],
            out_w: vec![0.0; HIDDEN],
            out_b: vec![0.0; 1],
        }
    }

    fn tensors_mut(&mut self) -> [&mut Vec<f32>; 4] {
        [
            &mut self.hidden_w,
            &mut self.hidden_b,
            &mut self.out_w,
            &mut self.out_b,
        ]
    }
}

/// Adam without clipping (DDPG's: burn's `AdamConfig::new()`, ε 1e-5) over one net.
pub struct Adam(dense::Adam<4>);

impl Adam {
    pub fn new<W: Tensors>() -> Self {
        let sizes = W::zeros().tensors_mut().map(|t| t.len());
        Adam(dense::Adam::new(sizes, 1e-5, None))
    }

    #[inline(always)]
    fn step<W: Tensors>(&mut self, lr: f64, weights: &mut W, grads: &mut W) {
        self.0.step(lr, weights.tensors_mut(), grads.tensors_mut())
    }
}

/// Scratch space, kept between steps so a step allocates nothing.
#[derive(Default)]
pub struct Scratch {
    actor_h: Vec<f32>,
    critic_h: Vec<f32>,
    critic_in: Vec<f32>,
    actions: Vec<f32>,
    q: Vec<f32>,
    targets: Vec<f32>,
    d_q: Vec<f32>,
    d_actions: Vec<f32>,
    d_hidden: Vec<f32>,
}

/// The actor's action `tanh(mean)` for every row of the normalised `observations`
/// (`[n][OBS_DIM]`), `[n][ACT_DIM]`. Compiled twice and chosen at run time as
/// [`Learner::step`] is, with the same bits either way.
pub fn actions<'s>(
    actor: &ActorWeights,
    observations: &[f32],
    scratch: &'s mut Scratch,
) -> &'s [f32] {
    #[cfg(target_arch = "x86_64")]
    if std::arch::is_x86_feature_detected!("avx2") {
        // SAFETY: the CPU has AVX2, checked on the line above.
        unsafe { actions_avx2(actor, observations, scratch) };
        return &scratch.actions;
    }
    actions_in(actor, observations, scratch);
    &scratch.actions
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
fn actions_avx2(actor: &ActorWeights, observations: &[f32], scratch: &mut Scratch) {
    actions_in(actor, observations, scratch)
}

/// The actor's forward pass; its hidden layer stays in `scratch.actor_h` for the backward pass.
#[inline(always)]
fn actions_in(actor: &ActorWeights, observations: &[f32], scratch: &mut Scratch) {
    dense::forward::<OBS_DIM, ACT_DIM>(
        observations,
        (&actor.hidden_w, &actor.hidden_b),
        (&actor.mean_w, &actor.mean_b),
        &mut scratch.actor_h,
        &mut scratch.actions,
    );
    for a in &mut scratch.actions {
        *a = a.tanh();
    }
}

/// `Q(s, a)` for rows of observations and actions into `scratch.q`, the critic's input in
/// `scratch.critic_in` and its hidden layer in `scratch.critic_h` for the backward pass.
#[inline(always)]
fn q_values_in(
    critic: &CriticWeights,
    observations: &[f32],
    actions: &[f32],
    scratch: &mut Scratch,
) {
    let n = observations.len() / OBS_DIM;
    assert_eq!(actions.len(), n * ACT_DIM, "action rows");
    scratch.critic_in.clear();
    for (o, a) in observations
        .chunks_exact(OBS_DIM)
        .zip(actions.chunks_exact(ACT_DIM))
    {
        scratch.critic_in.extend_from_slice(o);
        scratch.critic_in.extend_from_slice(a);
    }
    dense::forward::<CRITIC_IN, 1>(
        &scratch.critic_in,
        (&critic.hidden_w, &critic.hidden_b),
        (&critic.out_w, &critic.out_b),
        &mut scratch.critic_h,
        &mut scratch.q,
    );
}

/// One minibatch of transitions: normalised observations and next observations
/// (`[n][OBS_DIM]`), the actions taken (`[n][ACT_DIM]`) and the (scaled) rewards (`[n]`).
pub struct Batch<'a> {
    pub observations: &'a [f32],
    pub actions: &'a [f32],
    pub rewards: &'a [f32],
    pub next_observations: &'a [f32],
}

/// The critic's loss `mean((Q(s, a) − y)²)` over rows with targets `y`, and its gradient into
/// `grads` (overwritten).
#[inline(always)]
fn critic_loss_and_gradient_in(
    critic: &CriticWeights,
    observations: &[f32],
    actions: &[f32],
    targets: &[f32],
    scratch: &mut Scratch,
    grads: &mut CriticWeights,
) -> f32 {
    let n = targets.len();
    let inv_n = 1.0 / n as f32;
    q_values_in(critic, observations, actions, scratch);
    scratch.d_q.resize(n, 0.0);
    scratch.d_hidden.resize(n * TILE, 0.0);
    let mut sq_sum = 0f32;
    for s in 0..n {
        let err = scratch.q[s] - targets[s];
        sq_sum += err * err;
        scratch.d_q[s] = 2.0 * err * inv_n;
    }
    backward_layers::<1, CRITIC_IN>(
        &scratch.critic_in,
        &scratch.critic_h,
        &scratch.d_q,
        &critic.out_w,
        &mut scratch.d_hidden,
        OutputGradients {
            w: &mut grads.out_w,
            b: &mut grads.out_b,
            hidden_w: &mut grads.hidden_w,
            hidden_b: &mut grads.hidden_b,
        },
    );
    sq_sum * inv_n
}

/// The actor's loss `−mean Q(s, μ(s))` over rows of normalised observations, and its gradient
/// (through the critic and the tanh; the critic is not changed) into `grads` (overwritten).
#[inline(always)]
fn actor_loss_and_gradient_in(
    actor: &ActorWeights,
    critic: &CriticWeights,
    observations: &[f32],
    scratch: &mut Scratch,
    grads: &mut ActorWeights,
) -> f32 {
    let n = observations.len() / OBS_DIM;
    let inv_n = 1.0 / n as f32;
    actions_in(actor, observations, scratch);
    let actions = std::mem::take(&mut scratch.actions);
    q_values_in(critic, observations, &actions, scratch);
    let loss = -scratch.q.iter().sum::<f32>() * inv_n;
    // The gradient at the critic's action inputs: d(−Q/n)/dh through the output layer and the
    // ReLU, then along the action rows of the hidden weight, eight running sums per action.
    scratch.d_actions.resize(n * ACT_DIM, 0.0);
    let action_rows: [&[f32]; ACT_DIM] = std::array::from_fn(|j| {
        &critic.hidden_w[(OBS_DIM + j) * HIDDEN..(OBS_DIM + j + 1) * HIDDEN]
    });
    let out_w: &[f32] = &critic.out_w;
    let d_q = -inv_n;
    for s in 0..n {
        let mut acc = [[0f32; LANES]; ACT_DIM];
        for t in 0..TILES {
            let h = &scratch.critic_h[tile_at(t, s, n)..tile_at(t, s, n) + TILE];
            for v in (0..TILE).step_by(LANES) {
                for k in 0..LANES {
                    let unit = t * TILE + v + k;
                    let dh = if h[v + k] > 0.0 {
                        d_q * out_w[unit]
                    } else {
                        0.0
                    };
                    for j in 0..ACT_DIM {
                        acc[j][k] += dh * action_rows[j][unit];
                    }
                }
            }
        }
        // Through the tanh: d tanh(m)/dm = 1 − tanh(m)².
        for j in 0..ACT_DIM {
            let a = actions[s * ACT_DIM + j];
            scratch.d_actions[s * ACT_DIM + j] = lane_sum(acc[j]) * (1.0 - a * a);
        }
    }
    scratch.actions = actions;
    scratch.d_hidden.resize(n * TILE, 0.0);
    backward_layers::<ACT_DIM, OBS_DIM>(
        observations,
        &scratch.actor_h,
        &scratch.d_actions,
        &actor.mean_w,
        &mut scratch.d_hidden,
        OutputGradients {
            w: &mut grads.mean_w,
            b: &mut grads.mean_b,
            hidden_w: &mut grads.hidden_w,
            hidden_b: &mut grads.hidden_b,
        },
    );
    loss
}

/// The two nets, their target copies, their optimisers and the step's buffers.
pub struct Learner {
    pub actor: ActorWeights,
    pub critic: CriticWeights,
    actor_target: ActorWeights,
    critic_target: CriticWeights,
    actor_adam: Adam,
    critic_adam: Adam,
    actor_grads: ActorWeights,
    critic_grads: CriticWeights,
    scratch: Scratch,
}

/// The losses of one step: the critic's before its update, the actor's (under the updated
/// critic) before its own.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct StepLosses {
    pub critic: f32,
    pub actor: f32,
}

impl Learner {
    /// Starts from `actor` and `critic`, with targets equal to them.
    pub fn new(actor: ActorWeights, critic: CriticWeights) -> Self {
        Learner {
            actor_target: actor.clone(),
            critic_target: critic.clone(),
            actor,
            critic,
            actor_adam: Adam::new::<ActorWeights>(),
            critic_adam: Adam::new::<CriticWeights>(),
            actor_grads: ActorWeights::zeros(),
            critic_grads: CriticWeights::zeros(),
            scratch: Scratch::default(),
        }
    }

    /// The actor's actions for rows of normalised observations.
    pub fn act(&mut self, observations: &[f32]) -> &[f32] {
        actions(&self.actor, observations, &mut self.scratch)
    }

    /// The target nets become copies of the nets (DDPG's hard target update).
    pub fn refresh_targets(&mut self) {
        self.actor_target.clone_from(&self.actor);
        self.critic_target.clone_from(&self.critic);
    }

    /// One gradient step of each net on `batch`: the critic towards
    /// `y = r + γ·Q'(s', μ'(s'))` (every transition bootstraps), then the actor up the updated
    /// critic. Compiled for AVX2 and for any x86-64, chosen at run time, same bits either way.
    pub fn step(&mut self, batch: &Batch, gamma: f32, learning_rate: f64) -> StepLosses {
        #[cfg(target_arch = "x86_64")]
        if std::arch::is_x86_feature_detected!("avx2") {
            // SAFETY: the CPU has AVX2, checked on the line above.
            return unsafe { self.step_avx2(batch, gamma, learning_rate) };
        }
        self.step_in(batch, gamma, learning_rate)
    }

    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx2")]
    fn step_avx2(&mut self, batch: &Batch, gamma: f32, learning_rate: f64) -> StepLosses {
        self.step_in(batch, gamma, learning_rate)
    }

    #[inline(always)]
    fn step_in(&mut self, batch: &Batch, gamma: f32, learning_rate: f64) -> StepLosses {
        let n = batch.rewards.len();
        assert_eq!(batch.observations.len(), n * OBS_DIM, "observation rows");
        assert_eq!(
            batch.next_observations.len(),
            n * OBS_DIM,
            "next observation rows"
        );
        assert_eq!(batch.actions.len(), n * ACT_DIM, "action rows");
        let scratch = &mut self.scratch;

        // ---- The TD targets, from the target nets ----
        actions_in(&self.actor_target, batch.next_observations, scratch);
        let next_actions = std::mem::take(&mut scratch.actions);
        q_values_in(
            &self.critic_target,
            batch.next_observations,
            &next_actions,
            scratch,
        );
        scratch.actions = next_actions;
        let mut targets = std::mem::take(&mut scratch.targets);
        targets.clear();
        targets.extend(
            batch
                .rewards
                .iter()
                .zip(&scratch.q)
                .map(|(r, q)| r + gamma * q),
        );

        // ---- The critic: one Adam step on the squared TD error ----
        let critic_loss = critic_loss_and_gradient_in(
            &self.critic,
            batch.observations,
            batch.actions,
            &targets,
            scratch,
            &mut self.critic_grads,
        );
        scratch.targets = targets;
        self.critic_adam
            .step(learning_rate, &mut self.critic, &mut self.critic_grads);

        // ---- The actor: one Adam step up the updated critic ----
        let actor_loss = actor_loss_and_gradient_in(
            &self.actor,
            &self.critic,
            batch.observations,
            scratch,
            &mut self.actor_grads,
        );
        self.actor_adam
            .step(learning_rate, &mut self.actor, &mut self.actor_grads);
        StepLosses {
            critic: critic_loss,
            actor: actor_loss,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::ddpg::TensorStep;
    use crate::dense::relative_difference;
    use crate::nets::{PolicyNet, ValueNet, matrix, training_device};
    use burn::prelude::*;
    use twin::noise::NoiseSource;

    fn max_relative_difference<W: Tensors + Clone>(a: &W, b: &W) -> f32 {
        let (mut a, mut b) = (a.clone(), b.clone());
        a.tensors_mut()
            .into_iter()
            .zip(b.tensors_mut())
            .map(|(a, b)| relative_difference(a, b))
            .fold(0.0, f32::max)
    }

    fn nets(seed: u64) -> (Actor, Critic) {
        let device = training_device();
        let mut rng = NoiseSource::new(seed);
        let actor = Actor {
            net: PolicyNet::new(OBS_DIM, ACT_DIM, &mut rng, &device),
        };
        let mut critic = Critic {
            net: ValueNet::new(CRITIC_IN, &mut rng, &device),
        };
        // A critic whose output layer is not tiny, so that the actor's gradient is not either.
        let mut w = CriticWeights::of(&critic);
        w.out_w.iter_mut().for_each(|x| *x *= 5.0);
        w.out_b[0] = 0.3;
        w.write_to(&mut critic);
        (actor, critic)
    }

    struct Rows {
        obs: Vec<f32>,
        acts: Vec<f32>,
        rewards: Vec<f32>,
        next: Vec<f32>,
    }

    /// 67 rows, so that every remainder path of the tiling runs (67 = 11·6 + 1).
    fn rows(seed: u64) -> Rows {
        let mut rng = NoiseSource::new(seed);
        let n = 67;
        let mut column = |len: usize, scale: f64| -> Vec<f32> {
            (0..len).map(|_| (scale * rng.gaussian()) as f32).collect()
        };
        Rows {
            obs: column(n * OBS_DIM, 1.0),
            acts: column(n * ACT_DIM, 0.5)
                .iter()
                .map(|a| a.clamp(-1.0, 1.0))
                .collect(),
            rewards: column(n, 1.0),
            next: column(n * OBS_DIM, 1.0),
        }
    }

    fn tensor(rows: &[f32], width: usize) -> Tensor<2> {
        matrix(
            &rows.chunks(width).collect::<Vec<_>>(),
            width,
            &training_device(),
        )
    }

    #[test]
    fn the_weights_go_out_and_back_unchanged() {
        let (actor, critic) = nets(1);
        let (mut a2, mut c2) = nets(2);
        ActorWeights::of(&actor).write_to(&mut a2);
        CriticWeights::of(&critic).write_to(&mut c2);
        assert_eq!(ActorWeights::of(&a2), ActorWeights::of(&actor));
        assert_eq!(CriticWeights::of(&c2), CriticWeights::of(&critic));
    }

    /// The actions and Q values are burn's, on a row count that takes every remainder path.
    #[test]
    fn the_forward_passes_are_burns() {
        let (actor, critic) = nets(3);
        let r = rows(4);
        let burn_actions = to_vec(actor.forward(tensor(&r.obs, OBS_DIM)));
        let burn_q = to_vec(critic.forward(tensor(&r.obs, OBS_DIM), tensor(&r.acts, ACT_DIM)));
        let mut scratch = Scratch::default();
        let ours = actions(&ActorWeights::of(&actor), &r.obs, &mut scratch).to_vec();
        assert!(
            relative_difference(&burn_actions, &ours) < 1e-5,
            "{ours:?} vs {burn_actions:?}"
        );
        q_values_in(&CriticWeights::of(&critic), &r.obs, &r.acts, &mut scratch);
        assert!(
            relative_difference(&burn_q, &scratch.q) < 1e-5,
            "{:?} vs {burn_q:?}",
            scratch.q
        );
    }

    /// Both losses and all eight gradients equal burn's autodiff on the same rows.
    #[test]
    fn the_losses_and_gradients_are_burns() {
        let (actor, critic) = nets(5);
        let r = rows(6);
        let device = training_device();
        let targets: Vec<f32> = r.rewards.iter().map(|x| 2.0 * x).collect();
        // The critic's.
        let q = critic.forward(tensor(&r.obs, OBS_DIM), tensor(&r.acts, ACT_DIM));
        let loss = (q - vector(&targets, &device)).square().mean();
        let burn_value = to_vec(loss.clone())[0];
        let g = loss.backward();
        let g2 = |t: Tensor<2>| to_vec(t.grad(&g).expect("a gradient"));
        let g1 = |l: &burn::nn::Linear| {
            to_vec(l.bias.as_ref().unwrap().val().grad(&g).expect("a gradient"))
        };
        let theirs = CriticWeights {
            hidden_w: g2(critic.net.hidden.weight.val()),
            hidden_b: g1(&critic.net.hidden),
            out_w: g2(critic.net.out.weight.val()),
            out_b: g1(&critic.net.out),
        };
        let mut mine = CriticWeights::zeros();
        let our_value = critic_loss_and_gradient_in(
            &CriticWeights::of(&critic),
            &r.obs,
            &r.acts,
            &targets,
            &mut Scratch::default(),
            &mut mine,
        );
        assert!(
            (our_value - burn_value).abs() <= 1e-5 * burn_value.abs().max(1.0),
            "critic loss {our_value} vs {burn_value}"
        );
        let difference = max_relative_difference(&mine, &theirs);
        assert!(difference < 1e-4, "critic gradients differ by {difference}");

        // The actor's, through the critic.
        let s = tensor(&r.obs, OBS_DIM);
        let loss = critic.forward(s.clone(), actor.forward(s)).mean().neg();
        let burn_value = to_vec(loss.clone())[0];
        let g = loss.backward();
        let g2 = |t: Tensor<2>| to_vec(t.grad(&g).expect("a gradient"));
        let g1 = |l: &burn::nn::Linear| {
            to_vec(l.bias.as_ref().unwrap().val().grad(&g).expect("a gradient"))
        };
        let theirs = ActorWeights {
            hidden_w: g2(actor.net.hidden.weight.val()),
            hidden_b: g1(&actor.net.hidden),
            mean_w: g2(actor.net.mean.weight.val()),
            mean_b: g1(&actor.net.mean),
        };
        assert!(
            theirs.mean_w.iter().any(|g| g.abs() > 1e-6),
            "a vanishing actor gradient tests nothing"
        );
        let mut mine = ActorWeights::zeros();
        let our_value = actor_loss_and_gradient_in(
            &ActorWeights::of(&actor),
            &CriticWeights::of(&critic),
            &r.obs,
            &mut Scratch::default(),
            &mut mine,
        );
        assert!(
            (our_value - burn_value).abs() <= 1e-5 * burn_value.abs().max(1.0),
            "actor loss {our_value} vs {burn_value}"
        );
        let difference = max_relative_difference(&mine, &theirs);
        assert!(difference < 1e-4, "actor gradients differ by {difference}");
    }

    /// Five whole steps (targets, critic, Adam, actor, Adam) land where burn's do, with the
    /// targets refreshed after the third.
    #[test]
    fn whole_steps_land_where_burns_do() {
        let (actor, critic) = nets(7);
        let mut ours = Learner::new(ActorWeights::of(&actor), CriticWeights::of(&critic));
        let mut theirs = TensorStep::new(actor, critic);
        for step in 0..5 {
            let r = rows(30 + step);
            let batch = Batch {
                observations: &r.obs,
                actions: &r.acts,
                rewards: &r.rewards,
                next_observations: &r.next,
            };
            let mine = ours.step(&batch, 0.99, 1e-3);
            let burn = theirs.step(&batch, 0.99, 1e-3);
            for (m, b) in [(mine.critic, burn.critic), (mine.actor, burn.actor)] {
                assert!(
                    (m - b).abs() <= 1e-4 * b.abs().max(1.0),
                    "step {step}: loss {m} vs {b}"
                );
            }
            let actor_difference =
                max_relative_difference(&ours.actor, &ActorWeights::of(&theirs.actor));
            let critic_difference =
                max_relative_difference(&ours.critic, &CriticWeights::of(&theirs.critic));
            assert!(
                actor_difference < 1e-4 && critic_difference < 1e-4,
                "step {step}: actor differs by {actor_difference}, critic by {critic_difference}"
            );
            if step == 2 {
                ours.refresh_targets();
                theirs.refresh_targets();
            }
        }
        assert_eq!(ours.actor_adam.0.time(), 5);
    }

    /// The AVX2 build of the whole step and the portable one give the same bits.
    #[cfg(target_arch = "x86_64")]
    #[test]
    fn both_builds_give_the_same_bits() {
        if !std::arch::is_x86_feature_detected!("avx2") {
            eprintln!("skipped: this CPU has no AVX2, so only the portable build runs");
            return;
        }
        let (actor, critic) = nets(9);
        let (a, c) = (ActorWeights::of(&actor), CriticWeights::of(&critic));
        let (mut portable, mut wide) = (Learner::new(a.clone(), c.clone()), Learner::new(a, c));
        for step in 0..3 {
            let r = rows(40 + step);
            let batch = Batch {
                observations: &r.obs,
                actions: &r.acts,
                rewards: &r.rewards,
                next_observations: &r.next,
            };
            let l1 = portable.step_in(&batch, 0.99, 1e-3);
            // SAFETY: AVX2 is there (checked above).
            let l2 = unsafe { wide.step_avx2(&batch, 0.99, 1e-3) };
            assert_eq!(
                (l1.critic.to_bits(), l1.actor.to_bits()),
                (l2.critic.to_bits(), l2.actor.to_bits())
            );
            assert_eq!(portable.actor, wide.actor);
            assert_eq!(portable.critic, wide.critic);
        }
        let mut s1 = Scratch::default();
        actions_in(&portable.actor, &rows(50).obs, &mut s1);
        let mut s2 = Scratch::default();
        // SAFETY: as above.
        unsafe { actions_avx2(&portable.actor, &rows(50).obs, &mut s2) };
        assert_eq!(s1.actions, s2.actions);
    }
}
