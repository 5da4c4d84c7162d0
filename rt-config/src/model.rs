//! The configuration model: one struct per TOML table.
//!
//! Every struct rejects unknown fields, so a typo (`rate_hzz`) is an error with its path instead
//! of a silently ignored setting. Defaults are the values of `config/humanoid-33dof.toml`
//! wherever a robot-independent default exists; the robot description itself has no default.

use serde::{Deserialize, Serialize};
use std::path::PathBuf;

/// The whole configuration of one robot deployment.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Config {
    #[serde(default)]
    pub ipc: IpcConfig,
    pub robot: RobotConfig,
    #[serde(default)]
    pub camera: CameraConfig,
    #[serde(default)]
    pub policy: PolicyConfig,
    #[serde(default)]
    pub executor: ExecutorConfig,
    pub proprio: ProprioConfig,
    #[serde(default)]
    pub simrobot: SimRobotConfig,
    #[serde(default)]
    pub rt: RtConfig,
    #[serde(default)]
    pub supervisor: SupervisorConfig,
    #[serde(default)]
    pub task: TaskConfig,
}

/// Shared-memory naming.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct IpcConfig {
    /// First component of every service and node name (`<prefix>/camera/stereo`). Two eatr
    /// systems on one machine (or two parallel tests) must use different prefixes.
    #[serde(default = "default_service_prefix")]
    pub service_prefix: String,
    /// Prefix of iceoryx2's files in `/dev/shm` (iceoryx2's default is `iox2_`). Give a
    /// second system on the same machine its own prefix too.
    #[serde(default = "default_iceoryx2_prefix")]
    pub iceoryx2_prefix: String,
    /// Period of every role's health sample on `<prefix>/health/<role>`, in ms.
    #[serde(default = "default_health_period_ms")]
    pub health_period_ms: u64,
}

impl Default for IpcConfig {
    fn default() -> Self {
        Self {
            service_prefix: default_service_prefix(),
            iceoryx2_prefix: default_iceoryx2_prefix(),
            health_period_ms: default_health_period_ms(),
        }
    }
}

fn default_service_prefix() -> String {
    "eatr".into()
}
fn default_iceoryx2_prefix() -> String {
    "iox2_".into()
}
fn default_health_period_ms() -> u64 {
    200
}

/// The robot: joints, body groups and the base-orientation part of the state vector.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RobotConfig {
    /// Human-readable robot name, shown by `eatrctl status`.
    pub name: String,
    /// Body groups in the order the policy's body-segmented encoder reads them
    /// (POLICY-SPEC: legs, arms, head, waist, pose).
    pub groups: Vec<String>,
    /// Actuator models referenced by `joints[].actuator`; they fix the MIT-mode scaling ranges.
    pub actuator_models: Vec<ActuatorModel>,
    /// Every actuated joint. The order of this list is the order of `q` in every eatr sample.
    pub joints: Vec<JointConfig>,
    /// Where the base-orientation quaternion sits in the state vector.
    pub pose: PoseConfig,
}

/// Ranges of one actuator model, used for MIT-mode float <-> uint scaling (symmetric ranges).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ActuatorModel {
    pub name: String,
    /// Position range `[-pos_range_rad, +pos_range_rad]` encoded in 16 bits.
    pub pos_range_rad: f64,
    /// Velocity range `[-vel_range_rad_s, +vel_range_rad_s]` encoded in 12 bits.
    pub vel_range_rad_s: f64,
    /// Torque range `[-effort_range_nm, +effort_range_nm]` encoded in 12 bits.
    pub effort_range_nm: f64,
    /// Stiffness range `[0, kp_max_nm_per_rad]` encoded in 12 bits.
    pub kp_max_nm_per_rad: f64,
    /// Damping range `[0, kd_max_nm_s_per_rad]` encoded in 12 bits.
    pub kd_max_nm_s_per_rad: f64,
}

/// One actuated joint.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct JointConfig {
    /// Unique name, e.g. `left_hip_pitch`.
    pub name: String,
    /// One of `robot.groups`.
    pub group: String,
    /// Index of this joint's position in the policy's state vector.
    pub state_index: usize,
    pub limits: JointLimits,
    /// Name of the CAN bus (one of `proprio.buses[].name`).
    pub bus: String,
    /// CAN id of the actuator on its bus (1..=0x7FF, unique per bus).
    pub motor_id: u16,
    /// Name of one of `robot.actuator_models`.
    pub actuator: String,
    /// Nominal standing pose, in rad; the simulated robot starts near it.
    pub home_rad: f64,
    /// Position gain sent with every tracking command, in N·m/rad.
    pub kp_nm_per_rad: f64,
    /// Damping gain sent with every tracking command, in N·m·s/rad.
    pub kd_nm_s_per_rad: f64,
}

/// Hard limits of one joint. Every command the executor sends lies inside them.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct JointLimits {
    pub pos_min_rad: f64,
    pub pos_max_rad: f64,
    /// Maximum speed, in rad/s (both directions).
    pub vel_rad_s: f64,
    /// Maximum torque, in N·m (both directions).
    pub effort_nm: f64,
}

/// Base orientation in the state vector.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PoseConfig {
    /// Group the quaternion belongs to (one of `robot.groups`).
    pub group: String,
    /// State-vector indices of the quaternion components w, x, y, z.
    pub state_index_wxyz: [usize; 4],
}

/// Where stereo frames come from.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum CameraSource {
    /// The synthetic stereo scene of `eatr-drivers` (`--sim` selects it).
    Sim,
    /// A V4L2 stereo device.
    V4l2,
    /// Recorded frames.
    Replay,
}

/// The head-mounted stereo camera.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CameraConfig {
    #[serde(default = "default_camera_source")]
    pub source: CameraSource,
    /// Width of one view, in pixels.
    #[serde(default = "default_width")]
    pub width_px: u32,
    /// Height of one view, in pixels.
    #[serde(default = "default_height")]
    pub height_px: u32,
    #[serde(default = "default_camera_rate")]
    pub rate_hz: f64,
    /// Distance between the two optical centres, in m.
    #[serde(default = "default_baseline")]
    pub baseline_m: f64,
    /// Horizontal field of view of one view, in degrees.
    #[serde(default = "default_hfov")]
    pub hfov_deg: f64,
    #[serde(default)]
    pub sim: SimSceneConfig,
    #[serde(default)]
    pub replay: CameraReplayConfig,
    #[serde(default)]
    pub v4l2: V4l2Config,
}

/// `camera.source = "v4l2"`: UVC / V4L2 devices.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct V4l2Config {
    /// `side_by_side`: one device whose frames hold both views (left half primary);
    /// `dual`: two devices paired by driver timestamp.
    #[serde(default)]
    pub layout: V4l2Layout,
    /// The side-by-side device, or the primary (left) one in `dual`.
    #[serde(default = "default_v4l2_device")]
    pub device: PathBuf,
    /// The auxiliary (right) device in `dual`.
    #[serde(default)]
    pub right_device: Option<PathBuf>,
    /// `yuyv` or `mjpeg` (decoded to RGB).
    #[serde(default)]
    pub pixel_format: V4l2PixelFormat,
    /// Frame size asked of each device, in pixels (side by side: both views, e.g. 640x240 or
    /// 1280x480); the driver may choose the nearest size it has. Views are cropped to the
    /// configured aspect ratio at their centre and resized to `camera.width_px` x `height_px`.
    #[serde(default = "default_v4l2_width")]
    pub capture_width_px: u32,
    #[serde(default = "default_v4l2_height")]
    pub capture_height_px: u32,
    /// Driver buffers (memory-mapped).
    #[serde(default = "default_v4l2_buffers")]
    pub buffers: u32,
    /// Largest driver-timestamp difference of a `dual` pair, in ms.
    #[serde(default = "default_sync_tolerance_ms")]
    pub sync_tolerance_ms: f64,
    /// A device silent this long counts as gone and is reopened, in ms.
    #[serde(default = "default_frame_timeout_ms")]
    pub frame_timeout_ms: u64,
    /// How often a gone device is tried again, in ms.
    #[serde(default = "default_reopen_ms")]
    pub reopen_ms: u64,
}

impl Default for V4l2Config {
    fn default() -> Self {
        Self {
            layout: V4l2Layout::default(),
            device: default_v4l2_device(),
            right_device: None,
            pixel_format: V4l2PixelFormat::default(),
            capture_width_px: default_v4l2_width(),
            capture_height_px: default_v4l2_height(),
            buffers: default_v4l2_buffers(),
            sync_tolerance_ms: default_sync_tolerance_ms(),
            frame_timeout_ms: default_frame_timeout_ms(),
            reopen_ms: default_reopen_ms(),
        }
    }
}

/// How the views reach the computer.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum V4l2Layout {
    #[default]
    SideBySide,
    Dual,
}

/// Pixel format asked of the device.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum V4l2PixelFormat {
    #[default]
    Yuyv,
    Mjpeg,
}

fn default_v4l2_device() -> PathBuf {
    PathBuf::from("/dev/video0")
}
fn default_v4l2_width() -> u32 {
    640
}
fn default_v4l2_height() -> u32 {
    240
}
fn default_v4l2_buffers() -> u32 {
    4
}
fn default_sync_tolerance_ms() -> f64 {
    5.0
}
fn default_frame_timeout_ms() -> u64 {
    1000
}
fn default_reopen_ms() -> u64 {
    500
}

/// `camera.source = "replay"`: frames from a recording (`eatrctl record`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, Default)]
#[serde(deny_unknown_fields)]
pub struct CameraReplayConfig {
    /// The MCAP recording, or a folder of PNG pairs with a `timestamps.csv` (see
    /// `eatr_recording::read_png_folder`); relative paths are relative to the config file.
    /// `--replay FILE` sets it.
    #[serde(default)]
    pub file: Option<PathBuf>,
    /// Start over at the end instead of stopping (the role then reports `replay finished`).
    #[serde(default, rename = "loop")]
    pub looping: bool,
    /// `realtime`: each pair at its recorded time; `fast`: as fast as the role can decode,
    /// stamped when sent (a capture-side check; the policy sees no real pace).
    #[serde(default)]
    pub pacing: ReplayPacing,
}

/// How fast a recording replays.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum ReplayPacing {
    #[default]
    Realtime,
    Fast,
}

impl Default for CameraConfig {
    fn default() -> Self {
        Self {
            source: default_camera_source(),
            width_px: default_width(),
            height_px: default_height(),
            rate_hz: default_camera_rate(),
            baseline_m: default_baseline(),
            hfov_deg: default_hfov(),
            sim: SimSceneConfig::default(),
            replay: CameraReplayConfig::default(),
            v4l2: V4l2Config::default(),
        }
    }
}

fn default_camera_source() -> CameraSource {
    CameraSource::V4l2
}
fn default_width() -> u32 {
    320
}
fn default_height() -> u32 {
    240
}
fn default_camera_rate() -> f64 {
    30.0
}
fn default_baseline() -> f64 {
    0.06
}
fn default_hfov() -> f64 {
    90.0
}

/// The synthetic scene rendered by the `sim` camera source.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SimSceneConfig {
    /// Height of the camera rig above the floor, in m.
    #[serde(default = "default_cam_height")]
    pub camera_height_m: f64,
    /// Downward pitch of the camera rig, in degrees.
    #[serde(default = "default_cam_pitch")]
    pub camera_pitch_deg: f64,
    /// Bottle position on the floor (forward, left of the rig), in m.
    #[serde(default = "default_bottle_xy")]
    pub bottle_xy_m: [f64; 2],
    /// Show an occluder (a hand-sized sphere) in front of the primary (left) camera only, all
    /// the time. For an occlusion at a given time and place, use `occlusion`.
    #[serde(default)]
    pub occluder: bool,
    /// Asymmetric occlusion of the method's evaluation: the occluder appears at `start_s` for
    /// `duration_s`, where `offset_m` puts it (`[camera.sim.occlusion]`; absent = none).
    #[serde(default)]
    pub occlusion: Option<OcclusionConfig>,
    /// Head motion: the rig turns and tilts with the measured `head_yaw`, `head_pitch`,
    /// `waist_yaw` and `waist_pitch` joints (capture then subscribes to proprio).
    #[serde(default)]
    pub head_motion: bool,
    /// Standard deviation of per-pixel sensor noise, in 8-bit intensity levels (0 = none).
    #[serde(default = "default_noise")]
    pub noise_std: f64,
}

impl Default for SimSceneConfig {
    fn default() -> Self {
        Self {
            camera_height_m: default_cam_height(),
            camera_pitch_deg: default_cam_pitch(),
            bottle_xy_m: default_bottle_xy(),
            occluder: false,
            occlusion: None,
            head_motion: false,
            noise_std: default_noise(),
        }
    }
}

/// The joints `camera.sim.head_motion` follows, in the order of `RigPose::following`.
pub const HEAD_MOTION_JOINTS: [&str; 4] = ["head_yaw", "head_pitch", "waist_yaw", "waist_pitch"];

/// An occluder (a hand-sized sphere) in front of the primary camera for a while.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct OcclusionConfig {
    /// When it appears, in s after capture starts.
    pub start_s: f64,
    /// How long it stays, in s; 0 = until capture stops.
    #[serde(default)]
    pub duration_s: f64,
    /// Its distance from the primary camera along the line of sight to the bottle, in m.
    #[serde(default = "default_occluder_distance")]
    pub distance_m: f64,
    /// Its radius, in m.
    #[serde(default = "default_occluder_radius")]
    pub radius_m: f64,
    /// Where it sits off that line of sight, `[right, down]` in the primary camera's frame, in
    /// m (`[0, 0]`: right on it, hiding the bottle in the primary view and not in the other).
    #[serde(default)]
    pub offset_m: [f64; 2],
}

impl SimSceneConfig {
    /// Whether the occluder is shown `t_s` seconds after capture started: always with
    /// `occluder`, else while `occlusion` is active.
    pub fn occluder_at(&self, t_s: f64) -> bool {
        self.occluder || self.occlusion.as_ref().is_some_and(|o| o.active(t_s))
    }
}

impl OcclusionConfig {
    /// Whether the occluder is there `t_s` seconds after capture started.
    pub fn active(&self, t_s: f64) -> bool {
        t_s >= self.start_s && (self.duration_s <= 0.0 || t_s < self.start_s + self.duration_s)
    }
}

fn default_occluder_distance() -> f64 {
    0.14
}
fn default_occluder_radius() -> f64 {
    0.035
}

fn default_cam_height() -> f64 {
    1.25
}
fn default_cam_pitch() -> f64 {
    40.0
}
fn default_bottle_xy() -> [f64; 2] {
    [0.9, 0.05]
}
fn default_noise() -> f64 {
    2.0
}

/// Which policy the `policy` role runs.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum PolicyKind {
    /// Chunks from a trajectory file or a generated reaching motion; no network.
    Replay,
    /// The EATR-Stereo network.
    Model,
}

/// The policy role.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PolicyConfig {
    #[serde(default = "default_policy_kind")]
    pub kind: PolicyKind,
    /// Inference rate, in Hz.
    #[serde(default = "default_policy_rate")]
    pub rate_hz: f64,
    /// A frame older than this is stale and the policy does not infer on it, in ms.
    #[serde(default = "default_camera_timeout")]
    pub camera_timeout_ms: f64,
    /// A state older than this is stale, in ms.
    #[serde(default = "default_state_timeout")]
    pub state_timeout_ms: f64,
    /// Largest allowed capture-time difference between the frame and the state used, in ms.
    #[serde(default = "default_max_skew")]
    pub max_skew_ms: f64,
    /// Instruction used until one arrives on `<prefix>/task/instruction`.
    #[serde(default = "default_instruction")]
    pub instruction: String,
    #[serde(default)]
    pub replay: ReplayConfig,
    #[serde(default)]
    pub model: ModelConfig,
}

impl Default for PolicyConfig {
    fn default() -> Self {
        Self {
            kind: default_policy_kind(),
            rate_hz: default_policy_rate(),
            camera_timeout_ms: default_camera_timeout(),
            state_timeout_ms: default_state_timeout(),
            max_skew_ms: default_max_skew(),
            instruction: default_instruction(),
            replay: ReplayConfig::default(),
            model: ModelConfig::default(),
        }
    }
}

/// Variants of the EATR-Stereo network (POLICY-SPEC; the method's nine configurations).
pub const MODEL_VARIANTS: [&str; 9] = [
    "mono",
    "wide",
    "gr00t",
    "stereopolicy",
    "main-xattn",
    "cvat",
    "cvat-flat",
    "stereo-route",
    "eatr",
];
/// Width presets of the network.
pub const MODEL_PRESETS: [&str; 3] = ["tiny", "cpu", "paper"];

/// Frozen backbone of the network.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum BackboneKind {
    /// A deterministic random frozen patch encoder and hashed word embedding: no download.
    Seeded,
    /// EfficientNet-Lite0 ImageNet features and all-MiniLM-L6-v2 text tokens (fetched
    /// by `tools/fetch-encoders.sh`).
    Pretrained,
}

/// The EATR-Stereo network of `policy.kind = "model"`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ModelConfig {
    /// One of [`MODEL_VARIANTS`].
    #[serde(default = "default_model_variant")]
    pub variant: String,
    /// One of [`MODEL_PRESETS`].
    #[serde(default = "default_model_preset")]
    pub preset: String,
    #[serde(default = "default_backbone")]
    pub backbone: BackboneKind,
    /// A weights file (`eatrctl model init` writes one); relative paths are relative to the
    /// config file. Unset: weights are initialised from `seed` on first run and kept in
    /// `cache_dir`, so every run with the same seed uses the same network.
    #[serde(default)]
    pub weights: Option<PathBuf>,
    /// Seed of the initial weights and of the seeded backbone.
    #[serde(default)]
    pub seed: u64,
    /// Where initialised weights are cached. Unset: `$EATR_CACHE_DIR`, else
    /// `$XDG_CACHE_HOME/eatr`, else `~/.cache/eatr`.
    #[serde(default)]
    pub cache_dir: Option<PathBuf>,
    /// Directory of the pretrained encoders (`tools/fetch-encoders.sh`). Unset:
    /// `$EATR_ENCODERS_DIR`, else `<cache_dir>/encoders`.
    #[serde(default)]
    pub encoders_dir: Option<PathBuf>,
    /// Seed of the sampler's noise (each inference draws fresh noise from this stream).
    #[serde(default)]
    pub noise_seed: u64,
    /// Feature-map stride of the pretrained image encoder: 16 (300 tokens per 240 x 320
    /// view) or 32 (80 tokens).
    #[serde(default = "default_feature_stride")]
    pub feature_stride: usize,
}

impl Default for ModelConfig {
    fn default() -> Self {
        Self {
            variant: default_model_variant(),
            preset: default_model_preset(),
            backbone: default_backbone(),
            weights: None,
            seed: 0,
            cache_dir: None,
            encoders_dir: None,
            noise_seed: 0,
            feature_stride: default_feature_stride(),
        }
    }
}

fn default_feature_stride() -> usize {
    16
}

fn default_model_variant() -> String {
    "eatr".into()
}
fn default_model_preset() -> String {
    "cpu".into()
}
fn default_backbone() -> BackboneKind {
    BackboneKind::Seeded
}

fn default_policy_kind() -> PolicyKind {
    PolicyKind::Replay
}
fn default_policy_rate() -> f64 {
    10.0
}
fn default_camera_timeout() -> f64 {
    200.0
}
fn default_state_timeout() -> f64 {
    50.0
}
fn default_max_skew() -> f64 {
    100.0
}
fn default_instruction() -> String {
    "search for the bottle and put it in the red basket".into()
}

/// Where a replay policy takes its motion from.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum ReplaySource {
    /// A smooth periodic reaching motion of both arms, started from the measured pose.
    Reach,
    /// `replay.file`: one row of joint targets per executor tick (CSV or JSON).
    File,
}

/// The replay policy.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ReplayConfig {
    #[serde(default = "default_replay_source")]
    pub source: ReplaySource,
    /// Trajectory file for `source = "file"`; relative paths are relative to the config file.
    #[serde(default)]
    pub file: Option<PathBuf>,
    /// Start again from the first row after the last one (otherwise hold the last row).
    #[serde(default = "default_true")]
    pub loop_file: bool,
    /// Period of one reach out and back, in s.
    #[serde(default = "default_reach_period")]
    pub reach_period_s: f64,
    /// Peak shoulder/elbow excursion of the reach, in rad.
    #[serde(default = "default_reach_amplitude")]
    pub reach_amplitude_rad: f64,
    /// Time over which the motion fades in from the measured pose, in s.
    #[serde(default = "default_reach_ramp")]
    pub ramp_in_s: f64,
    /// Artificial delay between assembling an observation and publishing its chunk, in ms,
    /// so the robot loop sees a model's latency.
    #[serde(default)]
    pub latency_ms: f64,
    /// CPU time burnt per inference, in ms, so the robot loop can be tested next to a busy
    /// policy process (0 = none).
    #[serde(default)]
    pub compute_ms: f64,
}

impl Default for ReplayConfig {
    fn default() -> Self {
        Self {
            source: default_replay_source(),
            file: None,
            loop_file: true,
            reach_period_s: default_reach_period(),
            reach_amplitude_rad: default_reach_amplitude(),
            ramp_in_s: default_reach_ramp(),
            latency_ms: 0.0,
            compute_ms: 0.0,
        }
    }
}

fn default_replay_source() -> ReplaySource {
    ReplaySource::Reach
}
fn default_true() -> bool {
    true
}
fn default_reach_period() -> f64 {
    8.0
}
fn default_reach_amplitude() -> f64 {
    0.5
}
fn default_reach_ramp() -> f64 {
    3.0
}

/// The executor: tick rate, chunk geometry, deadlines and safety margins.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ExecutorConfig {
    /// Control tick rate, in Hz.
    #[serde(default = "default_exec_rate")]
    pub rate_hz: f64,
    /// Rate at which commands are sent (a multiple of `rate_hz`; upsampled along the
    /// trajectory), in Hz.
    #[serde(default = "default_exec_rate")]
    pub command_rate_hz: f64,
    /// Rows per policy chunk.
    #[serde(default = "default_horizon")]
    pub horizon: usize,
    /// Ticks after the current one that a new chunk may not change.
    #[serde(default = "default_commit")]
    pub commit_ticks: usize,
    /// Ticks over which a new chunk is blended in.
    #[serde(default = "default_blend")]
    pub blend_steps: usize,
    /// Waypoints sampled for the blending B-spline.
    #[serde(default = "default_waypoints")]
    pub waypoints: usize,
    /// Fewest ticks between two chunk transitions.
    #[serde(default = "default_min_transition")]
    pub min_ticks_between_transitions: usize,
    /// No fresh chunk for this long: the executor drains the buffer, in ms.
    #[serde(default = "default_chunk_deadline")]
    pub chunk_deadline_ms: f64,
    /// Proprioception older than this puts the robot in SAFE, in ms.
    #[serde(default = "default_proprio_timeout")]
    pub proprio_timeout_ms: f64,
    /// Commands stay this far inside the position limits, in rad.
    #[serde(default = "default_margin")]
    pub limit_margin_rad: f64,
    /// Optional acceleration limit for every joint, in rad/s².
    #[serde(default)]
    pub accel_limit_rad_s2: Option<f64>,
    /// Damping gain of the SAFE command (zero stiffness), in N·m·s/rad.
    #[serde(default = "default_safe_kd")]
    pub safe_damping_nm_s_per_rad: f64,
    /// Duration of the ramp from the measured pose when motion starts, in s.
    #[serde(default = "default_startup_ramp")]
    pub startup_ramp_s: f64,
    /// When the buffer runs out (HOLD), time to bring a joint moving at its velocity limit to
    /// rest, in s (the acceleration limit is used instead where configured).
    #[serde(default = "default_hold_stop")]
    pub hold_stop_s: f64,
    /// A measured joint speed above this multiple of the joint's velocity limit trips the
    /// executor into SAFE until an explicit resume.
    #[serde(default = "default_trip_factor")]
    pub trip_velocity_factor: f64,
}

impl Default for ExecutorConfig {
    fn default() -> Self {
        Self {
            rate_hz: default_exec_rate(),
            command_rate_hz: default_exec_rate(),
            horizon: default_horizon(),
            commit_ticks: default_commit(),
            blend_steps: default_blend(),
            waypoints: default_waypoints(),
            min_ticks_between_transitions: default_min_transition(),
            chunk_deadline_ms: default_chunk_deadline(),
            proprio_timeout_ms: default_proprio_timeout(),
            limit_margin_rad: default_margin(),
            accel_limit_rad_s2: None,
            safe_damping_nm_s_per_rad: default_safe_kd(),
            startup_ramp_s: default_startup_ramp(),
            hold_stop_s: default_hold_stop(),
            trip_velocity_factor: default_trip_factor(),
        }
    }
}

fn default_exec_rate() -> f64 {
    10.0
}
fn default_horizon() -> usize {
    30
}
fn default_commit() -> usize {
    1
}
fn default_blend() -> usize {
    8
}
fn default_waypoints() -> usize {
    8
}
fn default_min_transition() -> usize {
    1
}
fn default_chunk_deadline() -> f64 {
    350.0
}
fn default_proprio_timeout() -> f64 {
    50.0
}
fn default_margin() -> f64 {
    0.02
}
fn default_safe_kd() -> f64 {
    2.0
}
fn default_startup_ramp() -> f64 {
    2.0
}
fn default_hold_stop() -> f64 {
    0.5
}
fn default_trip_factor() -> f64 {
    1.5
}

/// How frames reach a bus.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum BusTransport {
    /// Kernel SocketCAN on `interface`.
    Socketcan,
    /// eatr's shared-memory simulation transport (`--sim` selects it).
    Sim,
}

/// One CAN bus.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct BusConfig {
    /// Name joints refer to (`robot.joints[].bus`).
    pub name: String,
    /// Kernel interface, e.g. `can0`.
    pub interface: String,
    #[serde(default = "default_bitrate")]
    pub bitrate_bps: u32,
    #[serde(default = "default_transport")]
    pub transport: BusTransport,
}

fn default_bitrate() -> u32 {
    1_000_000
}
fn default_transport() -> BusTransport {
    BusTransport::Socketcan
}

/// The proprioception role (CAN bridge).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ProprioConfig {
    /// Replay the proprioception of this recording (`eatrctl record`) instead of running the
    /// CAN bridge: offline debugging of the policy on a recorded run (nothing is commanded).
    /// Relative paths are relative to the config file; `--replay FILE` sets it.
    #[serde(default)]
    pub replay: Option<PathBuf>,
    /// Command/reply cycles per second on every bus, in Hz.
    #[serde(default = "default_bus_rate")]
    pub bus_rate_hz: f64,
    /// A joint whose last reply is older than this is invalid, in ms.
    #[serde(default = "default_joint_timeout")]
    pub joint_timeout_ms: f64,
    /// How long after sending a cycle's commands the bridge waits for that cycle's replies
    /// before it publishes the state without the missing ones, in ms (less than a cycle).
    #[serde(default = "default_reply_window")]
    pub reply_window_ms: f64,
    /// An executor command older than this is stale: the bridge sends the damping hold
    /// instead (the executor died or hangs), in ms.
    #[serde(default = "default_command_timeout")]
    pub command_timeout_ms: f64,
    /// After a bus-off or a dead interface, the bridge tries the bus again this often, in ms.
    #[serde(default = "default_bus_retry")]
    pub bus_retry_ms: f64,
    /// Rate of the IMU's unsolicited quaternion frames, in Hz.
    #[serde(default = "default_imu_rate")]
    pub imu_rate_hz: f64,
    /// Bus the IMU is on.
    pub imu_bus: String,
    /// CAN id of the IMU's frames.
    #[serde(default = "default_imu_id")]
    pub imu_id: u16,
    /// CAN id actuators reply on.
    #[serde(default)]
    pub feedback_id: u16,
    /// Highest acceptable estimated bus load, in percent of the bit rate.
    #[serde(default = "default_max_load")]
    pub max_bus_load_pct: f64,
    pub buses: Vec<BusConfig>,
}

fn default_bus_rate() -> f64 {
    200.0
}
fn default_joint_timeout() -> f64 {
    50.0
}
fn default_reply_window() -> f64 {
    2.0
}
fn default_command_timeout() -> f64 {
    300.0
}
fn default_bus_retry() -> f64 {
    500.0
}
fn default_imu_rate() -> f64 {
    200.0
}
fn default_imu_id() -> u16 {
    0x07A
}
fn default_max_load() -> f64 {
    80.0
}

/// The simulated robot.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SimRobotConfig {
    /// Integration rate of the joint dynamics, in Hz.
    #[serde(default = "default_physics_rate")]
    pub physics_rate_hz: f64,
    /// Time constant of each joint's first-order tracking at nominal gains, in s.
    #[serde(default = "default_time_constant")]
    pub time_constant_s: f64,
    /// The simulated robot starts at `home_rad` plus a random offset up to this, in rad.
    #[serde(default = "default_initial_offset")]
    pub initial_offset_rad: f64,
    /// Amplitude of the base's roll/pitch sway seen by the IMU, in degrees.
    #[serde(default = "default_sway_amp")]
    pub sway_amplitude_deg: f64,
    /// Period of the sway, in s.
    #[serde(default = "default_sway_period")]
    pub sway_period_s: f64,
    /// Seed of the initial offsets.
    #[serde(default = "default_seed")]
    pub seed: u64,
}

impl Default for SimRobotConfig {
    fn default() -> Self {
        Self {
            physics_rate_hz: default_physics_rate(),
            time_constant_s: default_time_constant(),
            initial_offset_rad: default_initial_offset(),
            sway_amplitude_deg: default_sway_amp(),
            sway_period_s: default_sway_period(),
            seed: default_seed(),
        }
    }
}

fn default_physics_rate() -> f64 {
    400.0
}
fn default_time_constant() -> f64 {
    0.06
}
fn default_initial_offset() -> f64 {
    0.05
}
fn default_sway_amp() -> f64 {
    1.0
}
fn default_sway_period() -> f64 {
    4.0
}
fn default_seed() -> u64 {
    7
}

/// Real-time settings of every role.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, Default)]
#[serde(deny_unknown_fields)]
pub struct RtConfig {
    #[serde(default)]
    pub capture: RtRoleConfig,
    #[serde(default)]
    pub proprio: RtRoleConfig,
    #[serde(default)]
    pub policy: RtRoleConfig,
    #[serde(default)]
    pub executor: RtRoleConfig,
    #[serde(default)]
    pub simrobot: RtRoleConfig,
    #[serde(default)]
    pub task: RtRoleConfig,
    /// `eatrd up` itself.
    #[serde(default)]
    pub supervisor: RtRoleConfig,
}

/// Real-time settings of one role.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, Default)]
#[serde(deny_unknown_fields)]
pub struct RtRoleConfig {
    /// Lock all current and future memory (`mlockall`) so page faults never stall the loop.
    #[serde(default)]
    pub lock_memory: bool,
    /// SCHED_FIFO priority (1..=99) of the role's main loop; absent = normal scheduling.
    #[serde(default)]
    pub fifo_priority: Option<i32>,
    /// CPUs the role may run on; empty = all.
    #[serde(default)]
    pub cpus: Vec<usize>,
}

/// What `eatrd up` does when a role dies.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum RestartPolicy {
    /// Restart after any exit the supervisor did not ask for (exit code or signal).
    OnFailure,
    /// Never restart: the role's death stops the whole system.
    Never,
}

/// One role's restart policy (`[supervisor.restart]`); a role not listed restarts on failure.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RestartPolicies {
    pub capture: Option<RestartPolicy>,
    pub proprio: Option<RestartPolicy>,
    pub policy: Option<RestartPolicy>,
    pub executor: Option<RestartPolicy>,
    pub simrobot: Option<RestartPolicy>,
    pub task: Option<RestartPolicy>,
}

impl RestartPolicies {
    /// The policy of the role named `role` (`on-failure` unless configured).
    pub fn of(&self, role: &str) -> RestartPolicy {
        let configured = match role {
            "capture" => self.capture,
            "proprio" => self.proprio,
            "policy" => self.policy,
            "executor" => self.executor,
            "simrobot" => self.simrobot,
            "task" => self.task,
            _ => None,
        };
        configured.unwrap_or(RestartPolicy::OnFailure)
    }
}

/// The supervisor (`eatrd up`): restarts with exponential backoff, at most `max_restarts` per
/// role within `restart_window_s`; one more failure stops the system.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SupervisorConfig {
    /// Delay before the first restart of a role, in ms; doubled for each further restart in
    /// the window.
    #[serde(default = "default_backoff_ms")]
    pub restart_backoff_ms: f64,
    /// Longest delay before a restart, in ms.
    #[serde(default = "default_backoff_max_ms")]
    pub restart_backoff_max_ms: f64,
    /// Restarts of one role allowed within `restart_window_s`.
    #[serde(default = "default_max_restarts")]
    pub max_restarts: u32,
    /// Window over which restarts are counted, in s.
    #[serde(default = "default_restart_window")]
    pub restart_window_s: f64,
    /// Longest wait for a (re)started role's first health sample, in s.
    #[serde(default = "default_ready_timeout")]
    pub ready_timeout_s: f64,
    #[serde(default)]
    pub restart: RestartPolicies,
}

fn default_backoff_ms() -> f64 {
    200.0
}
fn default_backoff_max_ms() -> f64 {
    5000.0
}
fn default_max_restarts() -> u32 {
    5
}
fn default_restart_window() -> f64 {
    60.0
}
fn default_ready_timeout() -> f64 {
    20.0
}

impl Default for SupervisorConfig {
    fn default() -> Self {
        Self {
            restart_backoff_ms: default_backoff_ms(),
            restart_backoff_max_ms: default_backoff_max_ms(),
            max_restarts: default_max_restarts(),
            restart_window_s: default_restart_window(),
            ready_timeout_s: default_ready_timeout(),
            restart: RestartPolicies::default(),
        }
    }
}

/// The task sequencer (`eatrd task`): steps through the subtasks of a task file, one
/// instruction at a time, switching on completion signals over `<prefix>/task/progress`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TaskConfig {
    /// The task file (see `config/tasks/`); relative paths are relative to the config file.
    /// Unset: `eatrd up` runs no sequencer and instructions come from `eatrctl instruct`.
    #[serde(default)]
    pub file: Option<PathBuf>,
    /// Rate of the sequencer's loop (serving requests, publishing `task/state`), in Hz.
    #[serde(default = "default_task_rate_hz")]
    pub rate_hz: f64,
    /// How often the sequencer asks the executor again for an instruction it has not accepted
    /// yet (executor not running, or restarted), in ms.
    #[serde(default = "default_task_retry_ms")]
    pub retry_ms: u64,
}

fn default_task_rate_hz() -> f64 {
    10.0
}
fn default_task_retry_ms() -> u64 {
    500
}

impl Default for TaskConfig {
    fn default() -> Self {
        Self {
            file: None,
            rate_hz: default_task_rate_hz(),
            retry_ms: default_task_retry_ms(),
        }
    }
}
