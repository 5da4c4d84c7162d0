//! Recordings cut short (a recorder killed mid-write, a power loss) and hostile MCAP files:
//! a cut file reads up to its last complete chunk and `recover` makes it whole; no byte
//! sequence makes the reader panic.

use std::path::{Path, PathBuf};

use eatr_recording::{partial_path, recover, Reader, RecoverError, WriteError, Writer};
use eatr_shm_schema::{ProprioState, SampleHeader, ZeroValid};
use proptest::prelude::*;

fn scratch(name: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("eatr-cut-{}-{name}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    dir
}

fn names() -> Vec<String> {
    (0..33).map(|i| format!("joint_{i}")).collect()
}

fn state(seq: u64) -> Box<ProprioState> {
    let mut state = ProprioState::zeroed_box();
    state.header = SampleHeader::new(seq, 1_000_000 * seq);
    state.n_joints = 33;
    for j in 0..33 {
        state.q_rad[j] = (seq as f32) * 1e-3 + j as f32;
    }
    state
}

/// Writes `count` states to a recording for `path` and returns the writer unfinished.
fn unfinished(path: &Path, count: u64) -> Writer {
    let mut writer = Writer::create(path, &names()).unwrap();
    for seq in 1..=count {
        writer.proprio(&state(seq)).unwrap();
    }
    writer
}

#[test]
fn a_killed_recording_reads_to_its_last_chunk_and_recovers_whole() {
    let dir = scratch("killed");
    let path = dir.join("run.mcap");
    let written = 3000;
    let writer = unfinished(&path, written);
    let partial = partial_path(&path);
    assert!(
        partial.exists() && !path.exists(),
        "written under .partial until finished"
    );
    // A kill: no Drop runs (mcap's would write the summary), the buffered tail never reaches
    // the file.
    std::mem::forget(writer);

    let reader = Reader::open(&partial).unwrap();
    let cut = reader.truncation().expect("the file was cut short").clone();
    assert!(
        cut.messages > 0 && cut.messages < written,
        "some complete chunks read, the buffered tail lost: {cut}"
    );
    let states = reader.proprio_states().unwrap();
    assert_eq!(states.len() as u64, cut.messages);
    for (i, s) in states.iter().enumerate() {
        assert_eq!(s.header.seq, i as u64 + 1, "in order, none skipped");
    }
    assert_eq!(reader.joint_names(), names().as_slice());

    let recovery = recover(&partial).unwrap();
    assert_eq!(recovery.output, path);
    assert_eq!(recovery.messages, cut.messages);
    assert!(
        !partial.exists(),
        "the .partial is gone once its recovery is finished"
    );
    let whole = Reader::open(&path).unwrap();
    assert!(whole.truncation().is_none(), "recovered file is finished");
    assert_eq!(whole.joint_names(), names().as_slice());
    let recovered = whole.proprio_states().unwrap();
    assert_eq!(recovered.len(), states.len());
    for (a, b) in recovered.iter().zip(&states) {
        assert_eq!(a.header, b.header);
        assert_eq!(a.q_rad, b.q_rad);
    }
    // A finished file is left as it is.
    let again = recover(&path).unwrap();
    assert!(again.cut.is_none());
    assert_eq!(again.messages, cut.messages);
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn a_finished_recording_is_moved_to_its_name_and_a_leftover_partial_is_kept() {
    let dir = scratch("partial");
    let path = dir.join("run.mcap");
    unfinished(&path, 10).finish().unwrap();
    assert!(path.exists() && !partial_path(&path).exists());
    assert_eq!(
        Reader::open(&path).unwrap().proprio_states().unwrap().len(),
        10
    );

    // A leftover .partial (a recording cut short) is never replaced by a new one.
    let writer = unfinished(&path, 3000);
    std::mem::forget(writer);
    let before = std::fs::read(partial_path(&path)).unwrap();
    match Writer::create(&path, &names()) {
        Err(WriteError::PartialExists { partial }) => {
            assert_eq!(partial, partial_path(&path));
            let message = WriteError::PartialExists { partial }.to_string();
            assert!(message.contains("eatrctl record --recover"), "{message}");
        }
        other => panic!("expected PartialExists, got {:?}", other.err()),
    }
    assert_eq!(std::fs::read(partial_path(&path)).unwrap(), before);

    // Recovering it would replace the finished run.mcap: refused, nothing lost.
    match recover(&partial_path(&path)) {
        Err(RecoverError::OutputExists { output }) => assert_eq!(output, path),
        other => panic!("expected OutputExists, got {other:?}"),
    }
    assert_eq!(
        Reader::open(&path).unwrap().proprio_states().unwrap().len(),
        10
    );
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn a_link_planted_at_the_partial_path_is_not_followed() {
    let dir = scratch("link");
    let target = dir.join("precious.txt");
    std::fs::write(&target, "keep me").unwrap();
    let path = dir.join("run.mcap");
    std::os::unix::fs::symlink(&target, partial_path(&path)).unwrap();
    assert!(matches!(
        Writer::create(&path, &names()),
        Err(WriteError::PartialExists { .. })
    ));
    assert_eq!(std::fs::read_to_string(&target).unwrap(), "keep me");
    let err = Writer::create(&dir, &names()).err().unwrap().to_string();
    assert!(err.contains("is a directory"), "{err}");
    std::fs::remove_dir_all(&dir).unwrap();
}

/// A finished recording of four states, written once for every test that cuts or corrupts it.
fn small_recording() -> Vec<u8> {
    static BYTES: std::sync::OnceLock<Vec<u8>> = std::sync::OnceLock::new();
    BYTES
        .get_or_init(|| {
            let dir = scratch("small");
            let path = dir.join("small.mcap");
            unfinished(&path, 4).finish().unwrap();
            let bytes = std::fs::read(&path).unwrap();
            std::fs::remove_dir_all(&dir).unwrap();
            bytes
        })
        .clone()
}

/// Opens `bytes` as a recording and reads every query; returns whether it opened.
fn read_everything(bytes: &[u8], name: &str) -> bool {
    let dir = std::env::temp_dir().join(format!("eatr-hostile-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let path = dir.join(name);
    std::fs::write(&path, bytes).unwrap();
    let opened = match Reader::open(&path) {
        Ok(reader) => {
            let _ = reader.counts();
            let _ = reader.span_ns();
            let _ = reader.proprio_states();
            let _ = reader.frames();
            true
        }
        Err(e) => {
            assert!(
                e.to_string().contains(name),
                "the error names the file: {e}"
            );
            false
        }
    };
    std::fs::remove_file(&path).unwrap();
    opened
}

#[test]
fn every_cut_of_a_recording_opens_or_is_refused_by_name() {
    let bytes = small_recording();
    let mut readable = Vec::new();
    for len in 0..=bytes.len() {
        if read_everything(&bytes[..len], "cut.mcap") {
            let reader_dir = scratch("cut-count");
            let path = reader_dir.join("c.mcap");
            std::fs::write(&path, &bytes[..len]).unwrap();
            readable.push(Reader::open(&path).unwrap().proprio_states().unwrap().len());
            std::fs::remove_dir_all(&reader_dir).unwrap();
        }
    }
    assert_eq!(readable.last(), Some(&4), "the whole file reads whole");
    assert!(
        readable.windows(2).all(|w| w[0] <= w[1]),
        "a longer cut never reads fewer messages"
    );
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 512, ..ProptestConfig::default() })]

    /// Bytes changed anywhere in a valid recording: an error naming the file or a read, never
    /// a panic (proptest fails the case on a panic).
    #[test]
    fn corrupted_recordings_never_panic_the_reader(
        edits in proptest::collection::vec((any::<prop::sample::Index>(), any::<u8>()), 1..8),
    ) {
        let mut bytes = small_recording();
        for (index, value) in edits {
            let at = index.index(bytes.len());
            bytes[at] = value;
        }
        read_everything(&bytes, "corrupt.mcap");
    }

    /// Arbitrary bytes after the magic.
    #[test]
    fn arbitrary_bytes_never_panic_the_reader(
        tail in proptest::collection::vec(any::<u8>(), 0..300),
    ) {
        let mut bytes = b"\x89MCAP0\r\n".to_vec();
        bytes.extend(tail);
        read_everything(&bytes, "arbitrary.mcap");
    }
}

/// Found by the fuzzer (fuzz/regressions/mcap_reader/): a record claiming 2^64 - 1 bytes made
/// the MCAP library panic (an index overflow) — at the top level (17 bytes were enough) and
/// inside a chunk. Lengths are checked before the library reads anything, so no panic even
/// has to be caught; every input the fuzzer ever crashed on is read here.
#[test]
fn every_input_that_crashed_the_fuzzer_reads_without_a_panic() {
    use std::sync::atomic::{AtomicUsize, Ordering};
    static PANICS: AtomicUsize = AtomicUsize::new(0);
    let dir = concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/../fuzz/regressions/mcap_reader"
    );
    let mut inputs: Vec<_> = std::fs::read_dir(dir)
        .unwrap()
        .map(|e| e.unwrap().path())
        .collect();
    inputs.sort();
    assert!(inputs.len() >= 2, "{inputs:?}");
    let previous = std::panic::take_hook();
    std::panic::set_hook(Box::new(|_| {
        PANICS.fetch_add(1, Ordering::SeqCst);
    }));
    let mut outcomes = Vec::new();
    for input in &inputs {
        let bytes = std::fs::read(input).unwrap();
        outcomes.push(
            Reader::from_bytes(input, bytes).map(|r| (r.truncation().cloned(), r.counts().ok())),
        );
    }
    std::panic::set_hook(previous);
    assert_eq!(PANICS.load(Ordering::SeqCst), 0, "the library panicked");
    // The 17-byte one: the magic and a record that is not there, read as a cut file.
    let small = inputs
        .iter()
        .position(|p| p.ends_with("record-length-2e64"))
        .unwrap();
    let (cut, counts) = outcomes[small].as_ref().unwrap();
    assert_eq!(cut.as_ref().unwrap().messages, 0);
    assert_eq!(counts.as_ref().unwrap().len(), 0);
}
