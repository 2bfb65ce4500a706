//! Firing a scenario's `[[faults.inject]]` into a real autopilot's simulator at their
//! moments of the landing ([`crate::injection`]): parameters and PX4 failures over the truth
//! link, the companion link's delay or cut through its relay.

use std::time::Duration;

use tokio::sync::{mpsc, watch};
use tracing::{info, warn};

use super::ardupilot::{CompanionFault, TruthCommand};
use crate::injection::{Injected, Injection};

/// The injections of one flight, waiting for their moments.
pub(crate) struct Injector {
    waiting: Vec<(usize, Injection)>,
    /// Fired, with their end time [s, truth clock] still to come.
    running: Vec<(usize, f64, Injection)>,
    commands: mpsc::Sender<TruthCommand>,
    companion: watch::Sender<CompanionFault>,
    pub(crate) fired: Vec<Injected>,
}

impl Injector {
    pub(crate) fn new(
        injections: &[Injection],
        commands: mpsc::Sender<TruthCommand>,
        companion: watch::Sender<CompanionFault>,
    ) -> Self {
        Self {
            waiting: injections.iter().cloned().enumerate().collect(),
            running: Vec::new(),
            commands,
            companion,
            fired: Vec::new(),
        }
    }

    /// Fires what is due at truth time `t_s`, the drone `height_m` over the deck, the
    /// landing having started at `active_since` [s, truth clock].
    pub(crate) async fn step(&mut self, t_s: f64, height_m: f64, active_since: f64) {
        let into = t_s - active_since;
        let mut i = 0;
        while i < self.waiting.len() {
            let (index, injection) = &self.waiting[i];
            let due = match (injection.at_m, injection.after_s) {
                (Some(at_m), _) => height_m <= at_m,
                (None, Some(after)) => into >= after,
                (None, None) => false,
            };
            if !due {
                i += 1;
                continue;
            }
            let (index, injection) = (*index, injection.clone());
            self.waiting.remove(i);
            info!(
                index,
                after_s = into,
                height_m,
                "SITL fault: injected into the real autopilot's simulator"
            );
            self.start(&injection).await;
            self.fired.push(Injected {
                index,
                after_s: into,
                height_m,
                ended_after_s: None,
            });
            if let Some(for_s) = injection.for_s {
                self.running.push((index, t_s + for_s, injection));
            }
        }
        let mut j = 0;
        while j < self.running.len() {
            if self.running[j].1 > t_s {
                j += 1;
                continue;
            }
            let (index, _, injection) = self.running.remove(j);
            info!(index, after_s = into, "SITL fault: the injection ends");
            self.end(&injection).await;
            if let Some(f) = self.fired.iter_mut().find(|f| f.index == index) {
                f.ended_after_s = Some(into);
            }
        }
    }

    /// The fault begins: `set`, `px4_failure`, the companion link's fault.
    async fn start(&self, injection: &Injection) {
        self.apply(&injection.set, injection.px4_failure.as_ref())
            .await;
        if Self::on_companion(injection) {
            self.companion.send_replace(CompanionFault {
                delay: Duration::from_secs_f64(injection.companion_delay_s.unwrap_or(0.0)),
                cut: injection.companion_cut,
            });
        }
    }

    /// The fault ends: `then`, `px4_failure_then`, the companion link restored.
    async fn end(&self, injection: &Injection) {
        self.apply(&injection.then, injection.px4_failure_then.as_ref())
            .await;
        if Self::on_companion(injection) {
            self.companion.send_replace(CompanionFault::default());
        }
    }

    fn on_companion(injection: &Injection) -> bool {
        injection.companion_cut || injection.companion_delay_s.is_some()
    }

    /// Sets `params` and sends `failure` over the truth link.
    async fn apply(
        &self,
        params: &std::collections::BTreeMap<String, f64>,
        failure: Option<&crate::injection::Px4Failure>,
    ) {
        for (name, value) in params {
            self.send(TruthCommand::Param(name.clone(), *value as f32))
                .await;
        }
        if let Some(f) = failure {
            let (unit, kind, instance) = f.codes();
            self.send(TruthCommand::InjectFailure(unit, kind, instance))
                .await;
        }
    }

    async fn send(&self, command: TruthCommand) {
        if self.commands.send(command).await.is_err() {
            warn!("SITL fault: the truth link has closed; the injection is lost");
        }
    }
}
