//! Operator requests on `eatr/control` (e-stop, resume, reset, instruction), applied to the
//! core in the cycle they arrive.

use eatr_executor::core::ExecutorCore;
use eatr_shm_schema::control_port::ControlAnswer;
use eatr_shm_schema::ipc::Publisher;
use eatr_shm_schema::{ControlKind, ControlRequest, TaskInstruction};

use crate::rt_log::{RtEvent, RtLog};

/// Applies one operator request to the core and says what happened.
pub(super) fn handle_control(
    core: &mut ExecutorCore,
    request: &ControlRequest,
    instructions: &mut Publisher<TaskInstruction>,
    instruction_id: &mut u32,
    now_ns: u64,
    log: &RtLog,
) -> ControlAnswer {
    let (accepted, message) = match request.kind() {
        Err(e) => (false, format!("refused: {e}")),
        Ok(ControlKind::Estop) => {
            core.estop();
            (true, "e-stop engaged: damping until resume".to_string())
        }
        Ok(ControlKind::Resume) => match core.resume() {
            Ok(()) => (
                true,
                "resumed: holding the measured pose, waiting for a chunk".to_string(),
            ),
            Err(e) => (false, format!("refused: {e}")),
        },
        Ok(ControlKind::Reset) => match core.reset() {
            Ok(()) => (
                true,
                "reset: holding the measured pose, waiting for a chunk".to_string(),
            ),
            Err(e) => (false, format!("refused: {e}")),
        },
        Ok(ControlKind::SimFault) => (
            false,
            "refused: fault injection goes to the simulated robot (eatr/sim/robot/faults)"
                .to_string(),
        ),
        Ok(ControlKind::SetInstruction) => match request.text() {
            None => (
                false,
                "refused: the instruction is not valid UTF-8".to_string(),
            ),
            Some(text) if text.trim().is_empty() => {
                (false, "refused: the instruction is empty".to_string())
            }
            Some(text) => {
                core.bump_epoch();
                *instruction_id += 1;
                let (id, epoch) = (*instruction_id, core.epoch());
                match instructions.send_with(now_ns, |i| {
                    i.epoch = epoch;
                    i.id = id;
                    i.set_text(text);
                }) {
                    Ok(_) => (true, format!("instruction {id} set: {text:?}")),
                    Err(e) => (false, format!("refused: {e}")),
                }
            }
        },
    };
    log.push(RtEvent::Control {
        kind: request.kind().ok(),
        accepted,
        epoch: core.epoch(),
        mode: core.mode(),
        pid: request.requester_pid,
    });
    ControlAnswer {
        accepted,
        epoch: core.epoch(),
        mode: core.mode(),
        message,
    }
}
