//! `eatrctl estop | resume | reset | instruct TEXT`: requests to the executor over
//! `<prefix>/control`, each acknowledged.
//!
//! Exit codes: 0 done; 1 refused by the executor (the reason is printed); 2 bad arguments or
//! config; 3 no executor is running; 4 no answer within the timeout.

use eatr_rt_config::Config;
use eatr_shm_schema::control_port::{ControlClient, ControlError};
use eatr_shm_schema::ipc::{Ipc, IpcOptions};
use eatr_shm_schema::{ControlKind, Mode};
use std::time::Duration;

pub fn request(config: &Config, kind: ControlKind, text: &str, timeout: Duration) -> u8 {
    let options = IpcOptions::new(&config.ipc.service_prefix, &config.ipc.iceoryx2_prefix);
    let name = format!(
        "{}.eatrctl-{}",
        config.ipc.service_prefix,
        std::process::id()
    );
    let result = Ipc::observer(&options, &name)
        .map_err(|e| e.to_string())
        .and_then(|ipc| {
            let mut client = ControlClient::new(&ipc).map_err(|e| e.to_string())?;
            Ok(client.request(kind, text, timeout))
        });
    match result {
        Err(e) => {
            eprintln!("eatrctl {kind}: {e}");
            2
        }
        Ok(Err(ControlError::NoServer(service))) => {
            eprintln!(
                "eatrctl {kind}: no executor serves {service}; is eatr running with this config?"
            );
            3
        }
        Ok(Err(e @ ControlError::Timeout(_))) => {
            eprintln!("eatrctl {kind}: {e}");
            4
        }
        Ok(Err(e)) => {
            eprintln!("eatrctl {kind}: {e}");
            2
        }
        Ok(Ok(response)) => {
            let mode = Mode::try_from(response.mode).map_or("unknown", Mode::as_str);
            let message = response.message().unwrap_or("<unreadable message>");
            let accepted = response.accepted == 1;
            println!(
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
