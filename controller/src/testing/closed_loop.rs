//! A controller stepped in closed loop, against the nonlinear plant model or
//! against its own linear prediction model, and recorded windows of such runs.

use std::time::Duration;

use common::msg::Obstacle;
use common::scenario::Scenario;

use super::plant::Plant;
use crate::{Controller, StepOutcome};

/// One controller and the state it controls.
///
/// [`ClosedLoop::control`] steps the controller at the current state,
/// [`ClosedLoop::advance`] moves the state on with an input; [`ClosedLoop::step`]
/// does both. The fields are open so a test can start elsewhere (`x`), aim
/// elsewhere (`target`), or inspect the controller between the two halves.
pub struct ClosedLoop {
    /// The controller.
    pub ctl: Controller,
    /// The current (absolute) state.
    pub x: Vec<f64>,
    /// The output set point given to every step.
    pub target: Vec<f64>,
    /// The budget of every step.
    pub budget: Duration,
    /// The nonlinear plant, or `None` for the controller's prediction model.
    plant: Option<Plant>,
}

/// The budget of a step unless [`ClosedLoop::with_budget`] says otherwise.
const DEFAULT_BUDGET: Duration = Duration::from_secs(10);

impl ClosedLoop {
    /// The controller of `s` against the nonlinear plant of `s`, from the
    /// plant's x0 towards the controller's target.
    pub fn on_plant(s: &Scenario) -> anyhow::Result<ClosedLoop> {
        let plant = Plant::from_scenario(s)?;
        let mut cl = ClosedLoop::on_prediction(s)?;
        cl.plant = Some(plant);
        Ok(cl)
    }

    /// The controller of `s` against its own linear prediction model
    /// ([`crate::design::Design::predict`]).
    pub fn on_prediction(s: &Scenario) -> anyhow::Result<ClosedLoop> {
        Ok(ClosedLoop {
            ctl: Controller::from_scenario(s)?,
            x: s.plant.x0.clone(),
            target: s.controller.target.clone(),
            budget: DEFAULT_BUDGET,
            plant: None,
        })
    }

    /// The same loop with every step given `budget`.
    pub fn with_budget(mut self, budget: Duration) -> ClosedLoop {
        self.budget = budget;
        self
    }

    /// One controller step at the current state, with the sensed `obstacles`.
    pub fn control(&mut self, obstacles: &[Obstacle]) -> &StepOutcome {
        self.ctl.step(&self.x, obstacles, &self.target, self.budget)
    }

    /// Holds `u` for one sample period, calling `each` with the state after
    /// every plant substep (once, after the step, on the prediction model).
    pub fn advance_observed(&mut self, u: &[f64], mut each: impl FnMut(&[f64])) {
        match &self.plant {
            Some(p) => p.advance_observed(&mut self.x, u, each),
            None => {
                self.x = self.ctl.design().predict(&self.x, u);
                each(&self.x);
            }
        }
    }

    /// Holds `u` for one sample period.
    pub fn advance(&mut self, u: &[f64]) {
        self.advance_observed(u, |_| {});
    }

    /// [`ClosedLoop::control`] then [`ClosedLoop::advance`] with its input;
    /// returns the step's outcome.
    pub fn step(&mut self, obstacles: &[Obstacle]) -> StepOutcome {
        let out = self.control(obstacles).clone();
        self.advance(&out.u);
        out
    }
}

/// The obstacles sensed at a state `x` on the way to a target `t`.
pub type ObstacleFn<'a> = dyn Fn(&[f64], &[f64]) -> Vec<Obstacle> + 'a;

/// The states visited by `steps` steps of the controller of `s` on its
/// prediction model from x0, each step given `budget` and the obstacles
/// `obstacles(x, target)` at its state (the replayable window of the benches).
pub fn record_states(
    s: &Scenario,
    steps: usize,
    budget: Duration,
    obstacles: &ObstacleFn<'_>,
) -> anyhow::Result<Vec<Vec<f64>>> {
    let mut cl = ClosedLoop::on_prediction(s)?.with_budget(budget);
    let mut out = Vec::with_capacity(steps);
    for _ in 0..steps {
        out.push(cl.x.clone());
        let obs = obstacles(&cl.x, &cl.target);
        let u = cl.control(&obs).u.clone();
        cl.advance(&u);
    }
    Ok(out)
}
