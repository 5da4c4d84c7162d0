//! One episode as a Parquet file, the way LeRobot v2.1 (pyarrow through HF `datasets`) lays it
//! out, through the `parquet` crate's low-level API:
//!
//! ```text
//! message schema {
//!   optional group observation.state (LIST) { repeated group list { optional float element; } }
//!   optional group action (LIST) { repeated group list { optional float element; } }
//!   optional group observation.images.left { optional binary bytes; optional binary path (STRING); }
//!   optional group observation.images.right { optional binary bytes; optional binary path (STRING); }
//!   optional float timestamp;
//!   optional int64 frame_index; optional int64 episode_index; optional int64 index;
//!   optional int64 task_index; optional int64 annotation.subtask;
//! }
//! ```
//!
//! Every field is nullable, as pyarrow writes them; only `annotation.subtask` is ever null (a
//! frame without a subtask) and `path` always is (the PNG is in `bytes`). The file's
//! `huggingface` key-value metadata holds the HF `datasets` features, so `datasets` loads the
//! lists as fixed-length sequences and the views as images. Numbers are Snappy-compressed; the
//! PNGs are stored as they are.
//!
//! Reading checks the schema before touching data, reads each column through a page reader
//! that refuses more values than the episode can have, and turns a panic inside the decoder
//! into an error.

use std::fs::File;
use std::panic::{catch_unwind, AssertUnwindSafe};
use std::path::Path;
use std::sync::atomic::{AtomicUsize, Ordering};
use std::sync::Arc;

use parquet::basic::{Compression, Encoding, LogicalType, Repetition, Type as PhysicalType};
use parquet::column::page::{Page, PageMetadata, PageReader};
use parquet::column::reader::ColumnReaderImpl;
use parquet::data_type::{ByteArray, ByteArrayType, DataType, FloatType, Int64Type};
use parquet::errors::ParquetError;
use parquet::file::metadata::KeyValue;
use parquet::file::properties::{EnabledStatistics, WriterProperties};
use parquet::file::reader::FileReader;
use parquet::file::serialized_reader::SerializedFileReader;
use parquet::file::writer::SerializedFileWriter;
use parquet::schema::types::{ColumnPath, SchemaDescriptor, Type, TypePtr};
use serde_json::json;

use crate::json::Node;
use crate::spec::key;
use crate::{DatasetError, Frame};

/// The int64 columns of one episode's frames, in [`key::INTS`] order.
pub(crate) struct IntColumns {
    pub frame_index: Vec<i64>,
    pub episode_index: Vec<i64>,
    pub index: Vec<i64>,
    pub task_index: Vec<i64>,
    pub subtask: Vec<Option<i64>>,
}

/// Rows written per `write_batch` call (bounds the copies of the PNG bytes held at once).
const WRITE_BATCH_ROWS: usize = 256;
/// Records asked of the decoder per call.
const READ_BATCH_RECORDS: usize = 4096;

fn list_of_float(name: &str) -> Result<Type, ParquetError> {
    let element = Type::primitive_type_builder("element", PhysicalType::FLOAT)
        .with_repetition(Repetition::OPTIONAL)
        .build()?;
    let list = Type::group_type_builder("list")
        .with_repetition(Repetition::REPEATED)
        .with_fields(vec![Arc::new(element)])
        .build()?;
    Type::group_type_builder(name)
        .with_repetition(Repetition::OPTIONAL)
        .with_logical_type(Some(LogicalType::List))
        .with_fields(vec![Arc::new(list)])
        .build()
}

fn image(name: &str) -> Result<Type, ParquetError> {
    let bytes = Type::primitive_type_builder("bytes", PhysicalType::BYTE_ARRAY)
        .with_repetition(Repetition::OPTIONAL)
        .build()?;
    let path = Type::primitive_type_builder("path", PhysicalType::BYTE_ARRAY)
        .with_repetition(Repetition::OPTIONAL)
        .with_logical_type(Some(LogicalType::String))
        .build()?;
    Type::group_type_builder(name)
        .with_repetition(Repetition::OPTIONAL)
        .with_fields(vec![Arc::new(bytes), Arc::new(path)])
        .build()
}

fn scalar(name: &str, physical: PhysicalType) -> Result<Type, ParquetError> {
    Type::primitive_type_builder(name, physical)
        .with_repetition(Repetition::OPTIONAL)
        .build()
}

/// The schema above; without the two image columns for a dataset whose views are videos.
fn schema(with_images: bool) -> Result<TypePtr, ParquetError> {
    let mut fields = vec![list_of_float(key::STATE)?, list_of_float(key::ACTION)?];
    if with_images {
        fields.push(image(key::LEFT)?);
        fields.push(image(key::RIGHT)?);
    }
    fields.push(scalar(key::TIMESTAMP, PhysicalType::FLOAT)?);
    for name in key::INTS {
        fields.push(scalar(name, PhysicalType::INT64)?);
    }
    Ok(Arc::new(
        Type::group_type_builder("schema")
            .with_fields(fields.into_iter().map(Arc::new).collect())
            .build()?,
    ))
}

/// HF `datasets` features of the columns (the `huggingface` metadata entry).
pub(crate) fn hf_features(state_width: usize, action_width: usize, with_images: bool) -> Node {
    let value = |dtype: &str| {
        Node::object([
            ("dtype", Node::from(json!(dtype))),
            ("_type", Node::from(json!("Value"))),
        ])
    };
    let sequence = |length: usize| {
        Node::object([
            ("feature", value("float32")),
            ("length", Node::from(json!(length))),
            ("_type", Node::from(json!("Sequence"))),
        ])
    };
    let mut features = vec![
        (key::STATE, sequence(state_width)),
        (key::ACTION, sequence(action_width)),
    ];
    if with_images {
        features.push((key::LEFT, Node::from(json!({"_type": "Image"}))));
        features.push((key::RIGHT, Node::from(json!({"_type": "Image"}))));
    }
    features.push((key::TIMESTAMP, value("float32")));
    for name in key::INTS {
        features.push((name, value("int64")));
    }
    Node::object([("info", Node::object([("features", Node::object(features))]))])
}

fn properties(hf: String) -> WriterProperties {
    let mut builder = WriterProperties::builder()
        .set_compression(Compression::SNAPPY)
        .set_dictionary_enabled(false)
        .set_key_value_metadata(Some(vec![KeyValue::new("huggingface".to_string(), hf)]));
    for view in [key::LEFT, key::RIGHT] {
        let bytes = ColumnPath::new(vec![view.to_string(), "bytes".to_string()]);
        builder = builder
            .set_column_compression(bytes.clone(), Compression::UNCOMPRESSED)
            .set_column_statistics_enabled(bytes, EnabledStatistics::None);
    }
    builder.build()
}

/// Writes one episode's frames (already validated) to `file`; the views too if
/// `with_images` (else they are in the episode's videos).
pub(crate) fn write_episode(
    file: &mut File,
    frames: &[Frame],
    ints: &IntColumns,
    state_width: usize,
    action_width: usize,
    with_images: bool,
) -> Result<(), ParquetError> {
    let hf = serde_json::to_string(&hf_features(state_width, action_width, with_images))
        .map_err(|e| ParquetError::General(e.to_string()))?;
    let mut writer =
        SerializedFileWriter::new(file, schema(with_images)?, Arc::new(properties(hf)))?;
    let mut row_group = writer.next_row_group()?;
    // The leaf columns in file order, numbered as in the schema with images (state, action,
    // left bytes and path, right bytes and path, timestamp, the ints).
    let leaves: Vec<usize> = if with_images {
        (0..12).collect()
    } else {
        [0, 1].into_iter().chain(6..12).collect()
    };
    let mut leaf = 0;
    while let Some(mut column) = row_group.next_column()? {
        let column_index = *leaves
            .get(leaf)
            .ok_or_else(|| ParquetError::General("schema has extra columns".into()))?;
        for (start, batch) in (0..frames.len())
            .step_by(WRITE_BATCH_ROWS)
            .map(|s| (s, &frames[s..frames.len().min(s + WRITE_BATCH_ROWS)]))
        {
            let n = batch.len();
            let rows = start..start + n;
            match column_index {
                0 | 1 => {
                    let width = if column_index == 0 {
                        state_width
                    } else {
                        action_width
                    };
                    let values: Vec<f32> = batch
                        .iter()
                        .flat_map(|f| {
                            if column_index == 0 {
                                f.state.iter()
                            } else {
                                f.action.iter()
                            }
                        })
                        .copied()
                        .collect();
                    let def = vec![3i16; n * width];
                    let rep: Vec<i16> = (0..n * width).map(|i| i16::from(i % width != 0)).collect();
                    column
                        .typed::<FloatType>()
                        .write_batch(&values, Some(&def), Some(&rep))?;
                }
                2 | 4 => {
                    let values: Vec<ByteArray> = batch
                        .iter()
                        .map(|f| {
                            let png = if column_index == 2 {
                                &f.left_png
                            } else {
                                &f.right_png
                            };
                            ByteArray::from(png.clone())
                        })
                        .collect();
                    column.typed::<ByteArrayType>().write_batch(
                        &values,
                        Some(&vec![2i16; n]),
                        None,
                    )?;
                }
                3 | 5 => {
                    // `path`: null in every row (definition level 1: the struct is there).
                    column
                        .typed::<ByteArrayType>()
                        .write_batch(&[], Some(&vec![1i16; n]), None)?;
                }
                6 => {
                    let values: Vec<f32> = batch.iter().map(|f| f.timestamp_s).collect();
                    column
                        .typed::<FloatType>()
                        .write_batch(&values, Some(&vec![1i16; n]), None)?;
                }
                7..=10 => {
                    let source = match column_index {
                        7 => &ints.frame_index,
                        8 => &ints.episode_index,
                        9 => &ints.index,
                        _ => &ints.task_index,
                    };
                    column.typed::<Int64Type>().write_batch(
                        &source[rows],
                        Some(&vec![1i16; n]),
                        None,
                    )?;
                }
                11 => {
                    let subtask = &ints.subtask[rows];
                    let values: Vec<i64> = subtask.iter().flatten().copied().collect();
                    let def: Vec<i16> = subtask.iter().map(|s| i16::from(s.is_some())).collect();
                    column
                        .typed::<Int64Type>()
                        .write_batch(&values, Some(&def), None)?;
                }
                _ => return Err(ParquetError::General("schema has extra columns".into())),
            }
        }
        column.close()?;
        leaf += 1;
    }
    row_group.close()?;
    writer.close()?;
    Ok(())
}

/// One episode's columns as read, before the values are checked.
#[derive(Debug, Default)]
pub(crate) struct EpisodeColumns {
    pub state: Vec<Vec<f32>>,
    pub action: Vec<Vec<f32>>,
    /// Empty unless images were asked for.
    pub left: Vec<Vec<u8>>,
    pub right: Vec<Vec<u8>>,
    pub timestamp: Vec<f32>,
    /// frame_index, episode_index, index, task_index (null refused).
    pub ints: [Vec<i64>; 4],
    pub subtask: Vec<Option<i64>>,
}

/// Reads the episode file at `path`, which must hold `rows` rows of the dataset's schema, lists
/// of `state_width` and `action_width` floats.
pub(crate) fn read_episode(
    path: &Path,
    rows: usize,
    state_width: usize,
    action_width: usize,
    with_images: bool,
) -> Result<EpisodeColumns, DatasetError> {
    match catch_unwind(AssertUnwindSafe(|| {
        read_episode_unguarded(path, rows, state_width, action_width, with_images)
    })) {
        Ok(result) => result,
        Err(panic) => {
            let what = panic
                .downcast_ref::<&str>()
                .map(|s| s.to_string())
                .or_else(|| panic.downcast_ref::<String>().cloned())
                .unwrap_or_else(|| "no message".to_string());
            Err(DatasetError::parquet(
                path,
                format!("the Parquet decoder gave up on the file ({what})"),
            ))
        }
    }
}

fn read_episode_unguarded(
    path: &Path,
    rows: usize,
    state_width: usize,
    action_width: usize,
    with_images: bool,
) -> Result<EpisodeColumns, DatasetError> {
    let file = File::open(path).map_err(|e| DatasetError::io(path, e))?;
    let file_len = file
        .metadata()
        .map_err(|e| DatasetError::io(path, e))?
        .len();
    let reader = SerializedFileReader::new(file)
        .map_err(|e| DatasetError::parquet(path, format!("not a readable Parquet file ({e})")))?;
    let metadata = reader.metadata();
    let mut file_rows: i64 = 0;
    for row_group in metadata.row_groups() {
        if row_group.num_rows() < 0 {
            return Err(DatasetError::parquet(
                path,
                "a row group has a negative row count",
            ));
        }
        file_rows = file_rows.saturating_add(row_group.num_rows());
    }
    if file_rows != rows as i64 {
        return Err(DatasetError::parquet(
            path,
            format!(
                "the file has {file_rows} rows but meta/episodes.jsonl gives the episode {rows} \
                 frames"
            ),
        ));
    }
    let schema = metadata.file_metadata().schema_descr();
    // Where each column chunk lies, checked before the decoder is asked for it (it asserts
    // on a negative offset, and indexes the chunks by the schema's columns).
    for (r, row_group) in metadata.row_groups().iter().enumerate() {
        if row_group.num_columns() != schema.num_columns() {
            return Err(DatasetError::parquet(
                path,
                format!(
                    "row group {r} has {} column chunks, the schema {} columns",
                    row_group.num_columns(),
                    schema.num_columns()
                ),
            ));
        }
        for chunk in row_group.columns() {
            let start = chunk
                .dictionary_page_offset()
                .unwrap_or(chunk.data_page_offset());
            let len = chunk.compressed_size();
            let inside = u64::try_from(start)
                .ok()
                .zip(u64::try_from(len).ok())
                .is_some_and(|(start, len)| start.saturating_add(len) <= file_len);
            if !inside {
                return Err(DatasetError::parquet(
                    path,
                    format!(
                        "row group {r}'s chunk of column `{}` is said to lie at {start}..+{len}, \
                         outside the file's {file_len} bytes",
                        chunk.column_path()
                    ),
                ));
            }
        }
    }
    let file = Leaves {
        path,
        reader: &reader,
        schema,
        rows,
    };
    let mut columns = EpisodeColumns {
        state: file.float_list(key::STATE, state_width)?,
        action: file.float_list(key::ACTION, action_width)?,
        ..EpisodeColumns::default()
    };
    if with_images {
        columns.left = file.image_bytes(key::LEFT)?;
        columns.right = file.image_bytes(key::RIGHT)?;
    }
    columns.timestamp = file
        .scalar::<FloatType>(key::TIMESTAMP, PhysicalType::FLOAT)?
        .into_iter()
        .enumerate()
        .map(|(row, v)| v.ok_or_else(|| null(path, row, key::TIMESTAMP)))
        .collect::<Result<_, _>>()?;
    for (i, name) in key::INTS[..4].iter().enumerate() {
        columns.ints[i] = file
            .scalar::<Int64Type>(name, PhysicalType::INT64)?
            .into_iter()
            .enumerate()
            .map(|(row, v)| v.ok_or_else(|| null(path, row, name)))
            .collect::<Result<_, _>>()?;
    }
    columns.subtask = file.scalar::<Int64Type>(key::SUBTASK, PhysicalType::INT64)?;
    Ok(columns)
}

fn null(path: &Path, row: usize, column: &str) -> DatasetError {
    DatasetError::Column {
        path: path.to_path_buf(),
        row,
        column: column.to_string(),
        reason: "the value is null".to_string(),
    }
}

/// A leaf column's values with its definition and repetition levels, every row group's in turn.
struct Leaf<V> {
    values: Vec<V>,
    def: Vec<i16>,
    rep: Vec<i16>,
    max_def: i16,
}

/// Where a leaf sits under its top-level field.
#[derive(Clone, Copy)]
enum Place {
    /// The field itself (a scalar column).
    Top,
    /// A child of a struct field.
    Field(&'static str),
    /// Anywhere below (a list's element, whatever the list's levels are named).
    Anywhere,
}

/// The leaf columns of one open file.
struct Leaves<'a> {
    path: &'a Path,
    reader: &'a SerializedFileReader<File>,
    schema: &'a SchemaDescriptor,
    rows: usize,
}

impl Leaves<'_> {
    fn schema_error(&self, column: &str, reason: impl std::fmt::Display) -> DatasetError {
        DatasetError::parquet(self.path, format!("column `{column}`: {reason}"))
    }

    /// The one leaf of top-level field `name` at `place`, with the physical type and
    /// repetition depth given.
    fn find(
        &self,
        name: &str,
        place: Place,
        physical: PhysicalType,
        max_rep: i16,
    ) -> Result<usize, DatasetError> {
        let candidates: Vec<usize> = (0..self.schema.num_columns())
            .filter(|&i| {
                let column = self.schema.column(i);
                let parts = column.path().parts();
                parts.first().map(String::as_str) == Some(name)
                    && match place {
                        Place::Top => parts.len() == 1,
                        Place::Field(field) => parts.len() == 2 && parts[1] == field,
                        Place::Anywhere => true,
                    }
            })
            .collect();
        let [index] = candidates[..] else {
            return Err(self.schema_error(
                name,
                if candidates.is_empty() {
                    "missing".to_string()
                } else {
                    format!("has {} leaf columns, expected one", candidates.len())
                },
            ));
        };
        let descr = self.schema.column(index);
        if descr.physical_type() != physical || descr.max_rep_level() != max_rep {
            return Err(self.schema_error(
                name,
                format!(
                    "is {} with repetition depth {}, expected {physical} with depth {max_rep}",
                    descr.physical_type(),
                    descr.max_rep_level()
                ),
            ));
        }
        Ok(index)
    }

    /// Reads leaf `index` whole, refusing more than `max_levels` levels in all.
    fn read<T: DataType>(
        &self,
        index: usize,
        max_levels: usize,
        name: &str,
    ) -> Result<Leaf<T::T>, DatasetError> {
        let descr = self.schema.column(index);
        let decode = |e: ParquetError| self.schema_error(name, format!("cannot be decoded ({e})"));
        let budget = Arc::new(AtomicUsize::new(max_levels));
        let mut leaf = Leaf {
            values: Vec::new(),
            def: Vec::new(),
            rep: Vec::new(),
            max_def: descr.max_def_level(),
        };
        for row_group in 0..self.reader.num_row_groups() {
            let pages = self
                .reader
                .get_row_group(row_group)
                .and_then(|rg| rg.get_column_page_reader(index))
                .map_err(decode)?;
            let pages = BoundedPages {
                inner: pages,
                levels_left: budget.clone(),
                max_levels,
                seen_dictionary: false,
            };
            let mut column = ColumnReaderImpl::<T>::new(descr.clone(), Box::new(pages));
            loop {
                let (records, values, levels) = column
                    .read_records(
                        READ_BATCH_RECORDS,
                        Some(&mut leaf.def),
                        Some(&mut leaf.rep),
                        &mut leaf.values,
                    )
                    .map_err(decode)?;
                if records == 0 && values == 0 && levels == 0 {
                    break;
                }
            }
        }
        Ok(leaf)
    }

    /// A list<float> column of `width` elements in every row.
    fn float_list(&self, name: &str, width: usize) -> Result<Vec<Vec<f32>>, DatasetError> {
        let index = self.find(name, Place::Anywhere, PhysicalType::FLOAT, 1)?;
        // Room for twice the values the episode should have, so that a list of the wrong
        // width is reported as such (below) rather than as too many values.
        let max_levels = self
            .rows
            .saturating_mul(width)
            .saturating_mul(2)
            .saturating_add(4096);
        let leaf = self.read::<FloatType>(index, max_levels, name)?;
        if leaf.def.len() != leaf.rep.len() {
            return Err(self.schema_error(name, "its levels do not line up"));
        }
        let mut rows: Vec<Vec<f32>> = Vec::new();
        let mut values = leaf.values.into_iter();
        for (&def, &rep) in leaf.def.iter().zip(&leaf.rep) {
            if rep == 0 || rows.is_empty() {
                if let Some(last) = rows.last() {
                    self.check_width(name, rows.len() - 1, last.len(), width)?;
                }
                rows.push(Vec::with_capacity(width));
            }
            let row = rows.len() - 1;
            if def != leaf.max_def {
                return Err(DatasetError::Column {
                    path: self.path.to_path_buf(),
                    row,
                    column: name.to_string(),
                    reason: format!(
                        "the list is null, empty or has a null element; every row needs {width} \
                         numbers"
                    ),
                });
            }
            let value = values
                .next()
                .ok_or_else(|| self.schema_error(name, "has fewer values than levels"))?;
            if let Some(row) = rows.last_mut() {
                row.push(value);
            }
        }
        if let Some(last) = rows.last() {
            self.check_width(name, rows.len() - 1, last.len(), width)?;
        }
        if rows.len() != self.rows {
            return Err(self.schema_error(
                name,
                format!("has {} rows, expected {}", rows.len(), self.rows),
            ));
        }
        Ok(rows)
    }

    fn check_width(
        &self,
        name: &str,
        row: usize,
        got: usize,
        width: usize,
    ) -> Result<(), DatasetError> {
        if got == width {
            Ok(())
        } else {
            Err(DatasetError::Column {
                path: self.path.to_path_buf(),
                row,
                column: name.to_string(),
                reason: format!(
                    "the list has {got} numbers, expected {width} (one per name in meta/info.json)"
                ),
            })
        }
    }

    /// A non-repeated column, `None` where null.
    fn scalar<T: DataType>(
        &self,
        name: &str,
        physical: PhysicalType,
    ) -> Result<Vec<Option<T::T>>, DatasetError> {
        let index = self.find(name, Place::Top, physical, 0)?;
        let leaf = self.read::<T>(index, self.rows, name)?;
        self.unnest(name, leaf)
    }

    fn unnest<V>(&self, name: &str, leaf: Leaf<V>) -> Result<Vec<Option<V>>, DatasetError> {
        let mut values = leaf.values.into_iter();
        let out: Vec<Option<V>> =
            if leaf.max_def == 0 {
                values.map(Some).collect()
            } else {
                let mut out = Vec::with_capacity(leaf.def.len());
                for &def in &leaf.def {
                    out.push(if def == leaf.max_def {
                        Some(values.next().ok_or_else(|| {
                            self.schema_error(name, "has fewer values than levels")
                        })?)
                    } else {
                        None
                    });
                }
                out
            };
        if out.len() != self.rows {
            return Err(self.schema_error(
                name,
                format!("has {} rows, expected {}", out.len(), self.rows),
            ));
        }
        Ok(out)
    }

    /// The `bytes` of an image struct column, each row's present.
    fn image_bytes(&self, name: &str) -> Result<Vec<Vec<u8>>, DatasetError> {
        let index = self.find(name, Place::Field("bytes"), PhysicalType::BYTE_ARRAY, 0)?;
        let leaf = self.read::<ByteArrayType>(index, self.rows, name)?;
        self.unnest(name, leaf)?
            .into_iter()
            .enumerate()
            .map(|(row, bytes)| {
                bytes
                    .map(|b| b.data().to_vec())
                    .ok_or_else(|| DatasetError::Column {
                        path: self.path.to_path_buf(),
                        row,
                        column: name.to_string(),
                        reason: "the image has no bytes (an image stored by path is not supported)"
                            .to_string(),
                    })
            })
            .collect()
    }
}

/// Passes pages through, refusing (as an error) a page that would take the column past the
/// number of values the episode can have (the decoder sizes its buffers by page headers) and a
/// dictionary-encoded data page with no dictionary before it (the decoder panics on one).
struct BoundedPages {
    inner: Box<dyn PageReader>,
    levels_left: Arc<AtomicUsize>,
    max_levels: usize,
    seen_dictionary: bool,
}

impl BoundedPages {
    fn admit(&mut self, page: &Page) -> parquet::errors::Result<()> {
        let n = page.num_values() as usize;
        if let Page::DictionaryPage { .. } = page {
            // A dictionary never needs more entries than the column has values.
            self.seen_dictionary = true;
            return if n <= self.max_levels {
                Ok(())
            } else {
                Err(ParquetError::General(format!(
                    "a dictionary page of {n} entries, more than the {} values the episode can have",
                    self.max_levels
                )))
            };
        }
        if matches!(
            page.encoding(),
            Encoding::RLE_DICTIONARY | Encoding::PLAIN_DICTIONARY
        ) && !self.seen_dictionary
        {
            return Err(ParquetError::General(
                "a dictionary-encoded data page with no dictionary page before it".to_string(),
            ));
        }
        let left = self.levels_left.load(Ordering::Relaxed);
        if n > left {
            return Err(ParquetError::General(format!(
                "the pages hold more than the {} values the episode can have",
                self.max_levels
            )));
        }
        self.levels_left.store(left - n, Ordering::Relaxed);
        Ok(())
    }
}

impl Iterator for BoundedPages {
    type Item = parquet::errors::Result<Page>;
    fn next(&mut self) -> Option<Self::Item> {
        self.get_next_page().transpose()
    }
}

impl PageReader for BoundedPages {
    fn get_next_page(&mut self) -> parquet::errors::Result<Option<Page>> {
        let page = self.inner.get_next_page()?;
        if let Some(page) = &page {
            self.admit(page)?;
        }
        Ok(page)
    }

    fn peek_next_page(&mut self) -> parquet::errors::Result<Option<PageMetadata>> {
        self.inner.peek_next_page()
    }

    fn skip_next_page(&mut self) -> parquet::errors::Result<()> {
        self.inner.skip_next_page()
    }

    fn at_record_boundary(&mut self) -> parquet::errors::Result<bool> {
        self.inner.at_record_boundary()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::image::tests::encode;

    fn write(path: &Path, rows: usize, state_width: usize) {
        let png = encode(3, 2, png::ColorType::Rgb, 1);
        let frames: Vec<Frame> = (0..rows)
            .map(|i| Frame {
                state: vec![i as f32; state_width],
                action: vec![0.0; 2],
                timestamp_s: 0.0,
                left_png: png.clone(),
                right_png: png.clone(),
                subtask: None,
            })
            .collect();
        let n = rows as i64;
        let ints = IntColumns {
            frame_index: (0..n).collect(),
            episode_index: vec![0; rows],
            index: (0..n).collect(),
            task_index: vec![0; rows],
            subtask: vec![None; rows],
        };
        let mut file = File::create(path).unwrap();
        write_episode(&mut file, &frames, &ints, state_width, 2, true).unwrap();
    }

    #[test]
    fn pages_holding_more_values_than_the_episode_can_are_refused_before_decoding() {
        let path =
            std::env::temp_dir().join(format!("eatr-dataset-pages-{}.parquet", std::process::id()));
        write(&path, 2000, 37);
        let columns = read_episode(&path, 2000, 37, 2, false).unwrap();
        assert_eq!(
            (columns.state.len(), columns.state[1999][36]),
            (2000, 1999.0)
        );
        assert_eq!(columns.subtask, vec![None; 2000]);
        // Read as a dataset of 1-wide states: 74000 values where at most 2 * 2000 + 4096 fit.
        let err = read_episode(&path, 2000, 1, 2, false)
            .unwrap_err()
            .to_string();
        assert!(
            err.contains("`observation.state`") && err.contains("more than the 8096 values"),
            "{err}"
        );
        // Slightly wrong widths are named as such.
        let err = read_episode(&path, 2000, 36, 2, false)
            .unwrap_err()
            .to_string();
        assert!(
            err.contains("row 0, column `observation.state`: the list has 37 numbers, expected 36"),
            "{err}"
        );
        std::fs::remove_file(&path).unwrap();
    }
}
