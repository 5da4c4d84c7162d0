//! `eatrctl estop | resume | reset | instruct TEXT`: requests to the executor over
//! `<prefix>/control`, each acknowledged; `eatrctl sim-fault` the same way to the simulated
//! robot over `<prefix>/sim/robot/faults`.
//!
//! Exit codes: 0 done; 1 refused (the reason is printed); 2 bad arguments or config; 3 nothing
//! serves the request (no executor, or no simulated robot); 4 no answer within the timeout.

use eatr_rt_config::Config;
use eatr_shm_schema::control_port::{ControlClient, ControlError};
use eatr_shm_schema::ipc::{Ipc, IpcOptions};
use eatr_shm_schema::{ControlKind, Mode};
use std::time::Duration;

/// Sends `kind` with `text` to the executor's `<prefix>/control`.
pub fn request(config: &Config, kind: ControlKind, text: &str, timeout: Duration) -> u8 {
    request_on(config, None, kind, text, timeout)
}

/// `eatrctl sim-fault`'s options; [`FaultOptions::spec`] turns them into the fault spec of
/// `eatr_drivers::can::apply_fault_spec`.
#[derive(clap::Args, Debug)]
pub struct FaultOptions {
    /// Clear every fault first.
    #[arg(long)]
    pub clear: bool,
    /// Probability that a motor does not answer a frame, 0..1.
    #[arg(long, value_name = "P", value_parser = eatr_tools::args::probability)]
    pub drop: Option<f64>,
    /// Probability that an answer is corrupted (wrong length or motor id), 0..1.
    #[arg(long, value_name = "P", value_parser = eatr_tools::args::probability)]
    pub corrupt: Option<f64>,
    /// Kill the motor of this joint (no answers, no torque); repeatable.
    #[arg(long, value_name = "JOINT")]
    pub dead: Vec<String>,
    /// Revive the motor of this joint; repeatable.
    #[arg(long, value_name = "JOINT")]
    pub alive: Vec<String>,
    /// Take a bus off for some milliseconds, then restart it, e.g. `can1:2000`; repeatable.
    #[arg(long, value_name = "BUS:MS")]
    pub bus_off: Vec<String>,
}

impl FaultOptions {
    pub fn spec(&self) -> String {
        let mut words = Vec::new();
        if self.clear {
            words.push("clear".to_string());
        }
        if let Some(p) = self.drop {
            words.push(format!("drop={p}"));
        }
        if let Some(p) = self.corrupt {
            words.push(format!("corrupt={p}"));
        }
        words.extend(self.dead.iter().map(|j| format!("dead={j}")));
        words.extend(self.alive.iter().map(|j| format!("alive={j}")));
        words.extend(self.bus_off.iter().map(|b| format!("bus_off={b}")));
        words.join(" ")
    }
}

/// Sends a fault spec to the simulated robot.
pub fn sim_fault(config: &Config, faults: &FaultOptions, timeout: Duration) -> u8 {
    let spec = faults.spec();
    if spec.is_empty() {
        eatr_tools::esay!("eatrctl sim-fault: nothing to do; give --clear, --drop, --corrupt, --dead, --alive or --bus-off");
        return 2;
    }
    let service = eatr_shm_schema::services::sim_fault_service_name(&config.ipc.service_prefix);
    request_on(
        config,
        Some(&service),
        ControlKind::SimFault,
        &spec,
        timeout,
    )
}

/// An observer node on `config`'s system for one eatrctl call.
pub fn observer(config: &Config) -> Result<Ipc, String> {
    let options = IpcOptions::new(&config.ipc.service_prefix, &config.ipc.iceoryx2_prefix);
    let name = format!(
        "{}.eatrctl-{}",
        config.ipc.service_prefix,
        std::process::id()
    );
    Ipc::observer(&options, &name).map_err(|e| e.to_string())
}

/// Exit code of a request that got no answer: 3 nothing serves it, 4 no answer in time, 2
/// anything else.
pub fn no_answer_code(e: &ControlError) -> u8 {
    match e {
        ControlError::NoServer(_) => 3,
        ControlError::Timeout(_) => 4,
        _ => 2,
    }
}

fn request_on(
    config: &Config,
    service: Option<&str>,
    kind: ControlKind,
    text: &str,
    timeout: Duration,
) -> u8 {
    let result = observer(config).and_then(|ipc| {
        let mut client = match service {
            None => ControlClient::new(&ipc),
            Some(service) => ControlClient::on_service(&ipc, service),
        }
        .map_err(|e| e.to_string())?;
        Ok(client.request(kind, text, timeout))
    });
    match result {
        Err(e) => {
            eatr_tools::esay!("eatrctl {kind}: {e}");
            2
        }
        Ok(Err(e)) => {
            eatr_tools::esay!("eatrctl {kind}: {e}");
            no_answer_code(&e)
        }
        Ok(Ok(response)) => {
            let mode = Mode::try_from(response.mode).map_or("unknown", Mode::as_str);
            let message =
                crate::printable::printable(response.message().unwrap_or("<unreadable message>"));
            let accepted = response.accepted == 1;
            eatr_tools::say!(
                "{kind}: {} — {message} (epoch {}, mode {mode})",
                if accepted { "done" } else { "refused" },
                response.epoch
            );
            if accepted {
                0
            } else {
                1
            }
        }
    }
}
