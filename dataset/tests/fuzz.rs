//! Random bytes, and valid files with random bytes changed or cut off, as `info.json`,
//! `episodes.jsonl` and an episode's Parquet file: an error (or, for a harmless change, a
//! dataset), never a panic.

mod common;

use std::fs;
use std::path::{Path, PathBuf};

use common::*;
use eatr_dataset::{Dataset, DatasetError};
use proptest::prelude::*;
use proptest::test_runner::{TestCaseError, TestRunner};

/// A written dataset and its pristine files, restored before each case.
struct Base {
    scratch: Scratch,
    originals: Vec<(PathBuf, Vec<u8>)>,
}

impl Base {
    fn new(name: &str) -> Base {
        let scratch = Scratch::new(name);
        write_two_episodes(&scratch);
        let originals = [
            "meta/info.json",
            "meta/episodes.jsonl",
            "meta/tasks.jsonl",
            "meta/modality.json",
            "data/chunk-000/episode_000001.parquet",
        ]
        .iter()
        .map(|p| {
            let path = scratch.path().join(p);
            let bytes = fs::read(&path).unwrap();
            (path, bytes)
        })
        .collect();
        Base { scratch, originals }
    }

    fn original(&self, name: &str) -> &[u8] {
        &self
            .originals
            .iter()
            .find(|(p, _)| p.ends_with(name))
            .unwrap()
            .1
    }

    /// Restores every file, then puts `bytes` in place of `name`.
    fn with(&self, name: &str, bytes: &[u8]) -> &Path {
        for (path, original) in &self.originals {
            fs::write(path, original).unwrap();
        }
        fs::write(self.scratch.path().join(name), bytes).unwrap();
        self.scratch.path()
    }
}

/// Where an edit lands in a file.
#[derive(Debug, Clone, Copy)]
enum Region {
    Anywhere,
    /// The last 1000 bytes: a Parquet file's footer, page index and last pages.
    NearEnd,
    /// A Parquet file's pages (between the leading magic and the footer): page headers,
    /// levels and values, not the metadata that says where they are. Anywhere in other files.
    Pages,
}

fn region() -> impl Strategy<Value = Region> {
    prop_oneof![
        Just(Region::Anywhere),
        Just(Region::NearEnd),
        Just(Region::Pages)
    ]
}

/// `original` with `edits` (position, byte) made in their regions, then cut at `cut`.
fn mutate(original: &[u8], edits: &[(usize, u8, Region)], cut: Option<usize>) -> Vec<u8> {
    let mut bytes = original.to_vec();
    let len = bytes.len();
    let pages = if len > 12 && original.ends_with(b"PAR1") {
        let footer = u32::from_le_bytes(original[len - 8..len - 4].try_into().unwrap()) as usize;
        4..len.saturating_sub(8 + footer).max(5)
    } else {
        0..len
    };
    for &(at, value, region) in edits {
        let at = match region {
            Region::Anywhere => at % len,
            Region::NearEnd => len - 1 - at % len.min(1000),
            Region::Pages => pages.start + at % (pages.end - pages.start),
        };
        bytes[at] = value;
    }
    if let Some(cut) = cut {
        bytes.truncate(cut % (bytes.len() + 1));
    }
    bytes
}

/// What the reader made of the dataset: every error is fine, a panic is not (it would fail
/// the test), and a decoder panic caught inside the crate is counted separately.
fn open_and_read_all(dir: &Path) -> Result<(), DatasetError> {
    let dataset = Dataset::open(dir)?;
    for e in 0..dataset.summary().episodes {
        dataset.read_episode(e, true)?;
    }
    Ok(())
}

fn caught_decoder_panic(result: &Result<(), DatasetError>) -> bool {
    matches!(result, Err(e) if e.to_string().contains("decoder gave up"))
}

/// Most cases keep the whole file (a cut file mostly fails at its footer).
fn maybe_cut() -> impl Strategy<Value = Option<usize>> {
    prop_oneof![3 => Just(None), 1 => any::<usize>().prop_map(Some)]
}

const META: [&str; 3] = ["meta/info.json", "meta/episodes.jsonl", "meta/tasks.jsonl"];
const EPISODE: &str = "data/chunk-000/episode_000001.parquet";

/// Runs `test` on `cases` values of `strategy` (one written dataset serves every case).
fn run<S: Strategy>(cases: u32, strategy: S, test: impl Fn(S::Value) -> Result<(), TestCaseError>)
where
    S::Value: std::fmt::Debug,
{
    let mut runner = TestRunner::new(ProptestConfig {
        cases,
        ..ProptestConfig::default()
    });
    if let Err(failure) = runner.run(&strategy, test) {
        panic!("{failure}");
    }
}

#[test]
fn random_bytes_as_meta_are_an_error() {
    let base = Base::new("fuzz-meta-random");
    let strategy = (
        0..META.len(),
        proptest::collection::vec(any::<u8>(), 0..600),
    );
    run(256, strategy, |(which, bytes)| {
        let dir = base.with(META[which], &bytes);
        prop_assert!(Dataset::open(dir).is_err());
        Ok(())
    });
}

#[test]
fn changed_or_cut_meta_never_panics() {
    let base = Base::new("fuzz-meta-mutated");
    let strategy = (
        0..META.len(),
        proptest::collection::vec((any::<usize>(), any::<u8>(), region()), 0..6),
        maybe_cut(),
    );
    run(512, strategy, |(which, edits, cut)| {
        let bytes = mutate(base.original(META[which]), &edits, cut);
        let dir = base.with(META[which], &bytes);
        let result = open_and_read_all(dir);
        prop_assert!(!caught_decoder_panic(&result), "{result:?}");
        Ok(())
    });
}

#[test]
fn random_bytes_as_an_episode_file_are_an_error() {
    let base = Base::new("fuzz-parquet-random");
    let strategy = (
        proptest::collection::vec(any::<u8>(), 0..2000),
        any::<bool>(),
    );
    run(512, strategy, |(bytes, magic)| {
        // With `magic`, the bytes are framed like Parquet (PAR1 ... footer length PAR1).
        let file = if magic {
            let footer = (bytes.len() as u32 / 2).to_le_bytes();
            [b"PAR1".as_slice(), &bytes, &footer, b"PAR1"].concat()
        } else {
            bytes
        };
        let dir = base.with(EPISODE, &file);
        let dataset = Dataset::open(dir).unwrap();
        prop_assert!(dataset.read_episode(1, true).is_err());
        prop_assert!(dataset.read_episode(1, false).is_err());
        Ok(())
    });
}

#[test]
fn a_changed_or_cut_episode_file_never_panics() {
    let base = Base::new("fuzz-parquet-mutated");
    let dataset = Dataset::open(base.scratch.path()).unwrap();
    let strategy = (
        proptest::collection::vec((any::<usize>(), any::<u8>(), region()), 1..8),
        maybe_cut(),
        any::<bool>(),
    );
    // EATR_DATASET_FUZZ_CASES=N for a longer run; EATR_DATASET_FUZZ_LOG=FILE: one outcome
    // per case, to see what the cases reach.
    let cases = std::env::var("EATR_DATASET_FUZZ_CASES")
        .ok()
        .and_then(|n| n.parse().ok())
        .unwrap_or(2048);
    let log = std::env::var_os("EATR_DATASET_FUZZ_LOG");
    run(cases, strategy, |(edits, cut, with_images)| {
        let bytes = mutate(base.original(EPISODE), &edits, cut);
        base.with(EPISODE, &bytes);
        let result = dataset.read_episode(1, with_images).map(|_| ());
        if let Some(log) = &log {
            use std::io::Write;
            let line = result
                .as_ref()
                .map_or_else(|e| e.to_string(), |()| "ok".to_string());
            let mut f = fs::OpenOptions::new()
                .create(true)
                .append(true)
                .open(log)
                .unwrap();
            writeln!(f, "{line}").unwrap();
        }
        prop_assert!(!caught_decoder_panic(&result), "{result:?}");
        Ok(())
    });
}

/// A case the mutation test once found: one byte of a page header turns a data page's
/// encoding into RLE_DICTIONARY in a column with no dictionary page, where the decoder panics
/// ("Decoder for dict should have been set"). The reader refuses the page before decoding.
#[test]
fn a_dictionary_encoded_page_without_a_dictionary_is_refused_before_decoding() {
    let base = Base::new("fuzz-parquet-no-dictionary");
    let dataset = Dataset::open(base.scratch.path()).unwrap();
    let bytes = mutate(
        base.original(EPISODE),
        &[(3111760359956501657, 16, Region::Pages)],
        None,
    );
    base.with(EPISODE, &bytes);
    let result = dataset.read_episode(1, false).map(|_| ());
    assert!(!caught_decoder_panic(&result), "{result:?}");
    let error = result.expect_err("a damaged page header must be an error");
    assert!(error.to_string().contains("no dictionary page"), "{error}");
}
