//! Execution worlds: where a plan's actions are carried out, which need not be the model the
//! planner searched in ("sim-to-sim": plan on one model of the world, execute in another).
//!
//! An [`ExecutionWorld`] holds the true state of an episode, executes one action at a time and
//! returns the state an observer would report. [`ModelWorld`] executes with the planning
//! model's own [`Domain::evaluate`] (the `none` mismatch: closed loop then reproduces open
//! loop). The domains provide perturbed worlds ([`crate::domain::pusht::execution`],
//! [`crate::domain::panda::execution`]). [`Rooted`] re-roots a domain at an observed state, so
//! that any search can plan from where the robot is.

use super::{ActionBounds, Domain, DomainError, Goal, MotionPrimitives, StateKey, Transition};

/// Why an action could not be executed.
#[derive(Debug, thiserror::Error, Clone, PartialEq)]
pub enum ExecutionError {
    /// The executed motion collided (or left the workspace / joint limits) in the execution
    /// world.
    #[error("collision in the execution world: {0}")]
    Collision(String),
    /// The action is malformed (wrong length, not finite).
    #[error("invalid action: {0}")]
    InvalidAction(String),
}

/// The world a plan is executed in.
pub trait ExecutionWorld<D: Domain> {
    /// A short description (`"model"`, `"rapier-dynamic(...)"`), for reports.
    fn describe(&self) -> String;
    /// Starts an episode at `start`; returns the observed start state.
    fn reset(&mut self, domain: &D, start: &D::State) -> D::State;
    /// Executes `action` from the current true state; returns the observed next state and the
    /// cost the planning model charges for the executed motion.
    fn execute(&mut self, domain: &D, action: &[f32]) -> Result<(D::State, f64), ExecutionError>;
}

/// Execution with the planning model itself: `evaluate` on the current state (no mismatch).
#[derive(Clone, Debug, Default)]
pub struct ModelWorld<S> {
    state: Option<S>,
}

impl<S> ModelWorld<S> {
    /// A model world (its state is set by [`ExecutionWorld::reset`]).
    pub fn new() -> Self {
        ModelWorld { state: None }
    }
}

impl<D: Domain> ExecutionWorld<D> for ModelWorld<D::State> {
    fn describe(&self) -> String {
        "model (no mismatch)".into()
    }
    fn reset(&mut self, _domain: &D, start: &D::State) -> D::State {
        self.state = Some(start.clone());
        start.clone()
    }
    fn execute(&mut self, domain: &D, action: &[f32]) -> Result<(D::State, f64), ExecutionError> {
        let s = self
            .state
            .as_ref()
            .expect("ModelWorld::execute before reset");
        if action.len() != domain.action_dim() || !action.iter().all(|v| v.is_finite()) {
            return Err(ExecutionError::InvalidAction(format!("{action:?}")));
        }
        let t = domain.evaluate(s, action);
        if !t.valid {
            return Err(ExecutionError::Collision(format!(
                "the model rejects action {action:?}"
            )));
        }
        self.state = Some(t.next.clone());
        Ok((t.next, t.cost))
    }
}

/// A domain re-rooted at another start state; everything else is the inner domain's.
///
/// Precondition: `start` passes the inner domain's [`Domain::check_start`] (checked by
/// [`Rooted::new`]).
pub struct Rooted<'a, D: Domain> {
    inner: &'a D,
    start: D::State,
}

impl<'a, D: Domain> Rooted<'a, D> {
    /// `inner` with its start replaced by `start`; refused when `start` cannot start a search.
    pub fn new(inner: &'a D, start: D::State) -> Result<Self, DomainError> {
        inner.check_start(&start)?;
        Ok(Rooted { inner, start })
    }

    /// The inner domain.
    pub fn inner(&self) -> &D {
        self.inner
    }
}

impl<D: Domain> Domain for Rooted<'_, D> {
    type State = D::State;
    fn name(&self) -> &str {
        self.inner.name()
    }
    fn start(&self) -> D::State {
        self.start.clone()
    }
    fn check_start(&self, s: &D::State) -> Result<(), DomainError> {
        self.inner.check_start(s)
    }
    fn observation_dim(&self) -> usize {
        self.inner.observation_dim()
    }
    fn observe(&self, s: &D::State, out: &mut Vec<f32>) {
        self.inner.observe(s, out)
    }
    fn action_dim(&self) -> usize {
        self.inner.action_dim()
    }
    fn action_bounds(&self) -> ActionBounds {
        self.inner.action_bounds()
    }
    fn evaluate(&self, s: &D::State, a: &[f32]) -> Transition<D::State> {
        self.inner.evaluate(s, a)
    }
    fn is_goal(&self, s: &D::State) -> bool {
        self.inner.is_goal(s)
    }
    fn distance_to_goal(&self, s: &D::State) -> f64 {
        self.inner.distance_to_goal(s)
    }
    fn state_key(&self, s: &D::State) -> StateKey {
        self.inner.state_key(s)
    }
    fn state_to_vec(&self, s: &D::State) -> Vec<f64> {
        self.inner.state_to_vec(s)
    }
    fn goal(&self) -> Goal {
        self.inner.goal()
    }
    // The inner domain's: re-rooting changes the start, not the primitives or the heuristic.
    fn motion_primitives(&self) -> Option<&dyn MotionPrimitives<State = D::State>> {
        self.inner.motion_primitives()
    }
}

impl<D: MotionPrimitives> MotionPrimitives for Rooted<'_, D> {
    fn primitives(&self) -> Vec<Vec<f32>> {
        self.inner.primitives()
    }
    fn heuristic(&self, s: &D::State) -> f64 {
        self.inner.heuristic(s)
    }
}
