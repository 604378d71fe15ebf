//! A rig made from a model, in-process ([`scr_core::model_rig`]): every run starts from the
//! model's rest, like the twin's fresh robot at rest. A learned model of a robot, not the
//! robot.

use scr_core::data::DataFormat;
use scr_core::model::LatentModel;
use scr_core::model_rig::{LABEL, ModelRig, ModelRigConfig};
use scr_core::protocol::Limits;

use super::runner::{Amends, Controller, InProcess, PlanRunner, Run, run_in_process};

/// The model rig of `--rig model:FILE`.
pub struct ModelRigRunner {
    rig: ModelRig,
    name: String,
}

impl ModelRigRunner {
    /// A rig from the plant `model` (named `name` in the report), seeded.
    pub fn new(model: LatentModel, name: &str, config: ModelRigConfig, seed: u64) -> anyhow::Result<Self> {
        Ok(Self {
            rig: ModelRig::new(model, config, seed)?,
            name: name.to_owned(),
        })
    }
}

impl PlanRunner for ModelRigRunner {
    fn describe(&self) -> String {
        format!(
            "the model rig `{}` in-process ({LABEL}; {})",
            self.name,
            self.rig.format().describe()
        )
    }

    fn format(&self) -> Option<DataFormat> {
        Some(self.rig.format())
    }

    fn limits(&self) -> Limits {
        let p = &self.rig.config().pressure;
        // The twin rig's limits, so a model rig plans as the twin does.
        Limits {
            max_pressure: vec![p.max_pressure; 4],
            max_step_change: 0.1,
            max_steps: 30_000,
            dt: self.rig.format().dt,
        }
    }

    fn run(&mut self, plan_id: &str, pressures: &[Vec<f32>]) -> anyhow::Result<Run> {
        Ok(self.run_closed(plan_id, pressures, &mut super::runner::OpenLoop)?.0)
    }

    fn run_closed(
        &mut self,
        _plan_id: &str,
        pressures: &[Vec<f32>],
        controller: &mut dyn Controller,
    ) -> anyhow::Result<(Run, Amends)> {
        self.rig.settle()?;
        run_in_process(self, pressures, controller)
    }
}

impl InProcess for ModelRigRunner {
    fn record(&mut self, run: &mut Run) -> anyhow::Result<()> {
        let o = self.rig.observe()?;
        run.frames.push(o.image);
        run.commanded.push(o.commanded.to_vec());
        run.measured.push(o.measured.to_vec());
        Ok(())
    }

    fn step(&mut self, command: [f64; 4]) -> anyhow::Result<()> {
        self.rig.command(command)?;
        Ok(self.rig.advance()?)
    }
}
