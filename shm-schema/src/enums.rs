//! Enumerations carried on the wire as `u32`, with checked conversion.
//!
//! Payloads store the raw `u32` (any bit pattern of shared memory must be a valid value); the
//! enums here convert with `try_from`, so an unknown value is an error, never undefined
//! behaviour.

use std::fmt;

macro_rules! wire_enum {
    ($(#[$meta:meta])* $name:ident { $($(#[$vmeta:meta])* $variant:ident = $value:expr => $text:expr),+ $(,)? }) => {
        $(#[$meta])*
        #[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
        #[repr(u32)]
        pub enum $name {
            $($(#[$vmeta])* $variant = $value),+
        }

        impl $name {
            /// Every value, in wire order.
            pub const ALL: &'static [$name] = &[$($name::$variant),+];

            /// The lower-case name used in logs, JSON and on the command line.
            pub fn as_str(self) -> &'static str {
                match self { $($name::$variant => $text),+ }
            }

            /// Parses the lower-case name.
            pub fn from_name(name: &str) -> Option<Self> {
                match name { $($text => Some($name::$variant),)+ _ => None }
            }
        }

        impl TryFrom<u32> for $name {
            type Error = UnknownWireValue;
            fn try_from(value: u32) -> Result<Self, Self::Error> {
                match value {
                    $($value => Ok($name::$variant),)+
                    _ => Err(UnknownWireValue { kind: stringify!($name), value }),
                }
            }
        }

        impl From<$name> for u32 {
            fn from(value: $name) -> u32 {
                value as u32
            }
        }

        impl fmt::Display for $name {
            fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
                f.write_str(self.as_str())
            }
        }
    };
}

/// A `u32` on the wire that names no variant.
#[derive(Debug, Clone, Copy, PartialEq, Eq, thiserror::Error)]
#[error("unknown {kind} value {value} on the wire (schema mismatch or corrupt sample)")]
pub struct UnknownWireValue {
    pub kind: &'static str,
    pub value: u32,
}

wire_enum! {
    /// Mode of the executor (DESIGN §5).
    Mode {
        /// Holding the measured pose until proprioception and a first chunk arrive.
        Starting = 1 => "starting",
        /// Following fresh chunks.
        Running = 2 => "running",
        /// No fresh chunk within the deadline: following the buffered trajectory.
        Draining = 3 => "draining",
        /// Buffer exhausted: holding the last target.
        Hold = 4 => "hold",
        /// Stale proprioception or a safety trip: damping only.
        Safe = 5 => "safe",
        /// Operator e-stop: damping only until an explicit resume.
        Estop = 6 => "estop",
    }
}

wire_enum! {
    /// The processes of eatr.
    Role {
        Capture = 1 => "capture",
        Proprio = 2 => "proprio",
        Policy = 3 => "policy",
        Executor = 4 => "executor",
        Simrobot = 5 => "simrobot",
        Supervisor = 6 => "supervisor",
        /// The task sequencer (optional).
        Task = 7 => "task",
        /// The remote link (optional): forwards the policy's inputs to a policy host over
        /// Zenoh and its chunks back (`[remote]`, docs/remote.md).
        Remote = 8 => "remote",
    }
}

wire_enum! {
    /// Pixel layout of a view in a [`crate::StereoFrame`].
    PixelFormat {
        /// 8-bit red, green, blue, interleaved, rows top to bottom, no padding.
        Rgb8 = 1 => "rgb8",
    }
}

wire_enum! {
    /// What an `eatr/control` request asks for.
    ControlKind {
        /// Damp every joint now and stay there until `resume`.
        Estop = 1 => "estop",
        /// Leave ESTOP or SAFE, re-anchored to the measured pose.
        Resume = 2 => "resume",
        /// Drop the buffered trajectory and start again from the measured pose.
        Reset = 3 => "reset",
        /// Set the instruction text (bumps the epoch).
        SetInstruction = 4 => "set_instruction",
        /// Simulation only, served by simrobot on `sim/robot/faults`: the text is a fault
        /// spec (`drop=P corrupt=P dead=JOINT alive=JOINT bus_off=BUS:MS clear`).
        SimFault = 5 => "sim_fault",
    }
}

wire_enum! {
    /// What a `task/progress` request asks of the task sequencer.
    TaskProgressKind {
        /// Only report where the sequencer is.
        Query = 1 => "query",
        /// The subtask is complete: switch to the next one.
        Done = 2 => "done",
        /// Give the subtask up and switch to the next one.
        Skip = 3 => "skip",
        /// Start the task again from its first subtask.
        Restart = 4 => "restart",
    }
}

wire_enum! {
    /// Where the task sequencer is.
    TaskPhase {
        /// The current subtask's instruction is not accepted by the executor yet (it is not
        /// running, or refused): the sequencer keeps asking.
        Pending = 1 => "pending",
        /// The current subtask's instruction is in force.
        Running = 2 => "running",
        /// An operator set another instruction (`eatrctl instruct`): the sequencer waits for
        /// `done`, `skip` or `restart` instead of fighting the operator.
        Overridden = 3 => "overridden",
        /// Every subtask is done or skipped.
        Finished = 4 => "finished",
    }
}

wire_enum! {
    /// Health of a role, as the role sees itself.
    RoleState {
        /// Started, not yet producing output.
        Starting = 1 => "starting",
        /// Producing output.
        Ok = 2 => "ok",
        /// Producing output with a problem (stale input, refused inferences, errors).
        Degraded = 3 => "degraded",
        /// Not producing output.
        Failed = 4 => "failed",
        /// Shutting down.
        Stopping = 5 => "stopping",
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_variant_round_trips_through_u32_and_name() {
        for &mode in Mode::ALL {
            assert_eq!(Mode::try_from(u32::from(mode)), Ok(mode));
            assert_eq!(Mode::from_name(mode.as_str()), Some(mode));
        }
        for &role in Role::ALL {
            assert_eq!(Role::try_from(u32::from(role)), Ok(role));
        }
        assert_eq!(
            Mode::try_from(0).unwrap_err().to_string(),
            "unknown Mode value 0 on the wire (schema mismatch or corrupt sample)"
        );
    }
}
