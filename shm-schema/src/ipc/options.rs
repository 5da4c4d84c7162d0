//! Where an eatr system lives in shared memory: the two prefixes that keep two systems (or two
//! parallel tests) on one machine apart, and the iceoryx2 configuration they imply.

use iceoryx2::config::Config as Iox2Config;
use iceoryx2::prelude::*;

use super::NodeCreateError;

/// Where an eatr system lives in shared memory.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct IpcOptions {
    /// First component of every service name (`<prefix>/camera/stereo`).
    pub service_prefix: String,
    /// Prefix of iceoryx2's files in `/dev/shm` and its root path (iceoryx2 default `iox2_`).
    pub iceoryx2_prefix: String,
}

impl IpcOptions {
    /// Options with eatr's defaults for `service_prefix`.
    pub fn new(service_prefix: &str, iceoryx2_prefix: &str) -> Self {
        Self {
            service_prefix: service_prefix.to_string(),
            iceoryx2_prefix: iceoryx2_prefix.to_string(),
        }
    }

    /// Options no other test or system uses: service and file prefixes carry `tag` and the
    /// process id, so parallel tests never see each other's samples or files.
    pub fn isolated_for_test(tag: &str) -> Self {
        let pid = std::process::id();
        // FNV-1a of the tag keeps the file prefix short and distinct per test.
        let tag_hash = tag.bytes().fold(0xcbf2_9ce4_8422_2325u64, |h, b| {
            (h ^ u64::from(b)).wrapping_mul(0x100_0000_01b3)
        });
        Self {
            iceoryx2_prefix: format!("eatrt{pid}x{:08x}_", tag_hash as u32),
            service_prefix: format!("{tag}-{pid}"),
        }
    }

    /// The iceoryx2 configuration for these options.
    pub fn iceoryx2_config(&self) -> Result<Iox2Config, NodeCreateError> {
        let mut config = Iox2Config::default();
        config.global.prefix = FileName::new(self.iceoryx2_prefix.as_bytes()).map_err(|_| {
            NodeCreateError::InvalidName(format!(
                "iceoryx2 prefix {:?} is not a valid file name",
                self.iceoryx2_prefix
            ))
        })?;
        Ok(config)
    }
}
