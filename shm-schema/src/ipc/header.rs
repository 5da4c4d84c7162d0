//! The contract between payloads and ports: every payload starts with a [`SampleHeader`], which
//! the publisher stamps and the subscriber checks, so the ports need a typed way to reach it.

use crate::SampleHeader;

/// Payloads whose first field is a [`SampleHeader`].
pub trait HasHeader {
    fn header(&self) -> &SampleHeader;
    fn header_mut(&mut self) -> &mut SampleHeader;
}

macro_rules! has_header {
    ($($ty:ty),+) => {$(
        impl HasHeader for $ty {
            fn header(&self) -> &SampleHeader { &self.header }
            fn header_mut(&mut self) -> &mut SampleHeader { &mut self.header }
        }
    )+};
}

has_header!(
    crate::StereoFrame,
    crate::ProprioState,
    crate::ActionChunk,
    crate::JointCommand,
    crate::ExecutorState,
    crate::TaskInstruction,
    crate::ControlRequest,
    crate::ControlResponse,
    crate::TaskState,
    crate::SimCanBatch
);
