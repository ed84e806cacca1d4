//! One recording session in the competition's format: a `.npz` with `frames` (T, 1, 86, 155)
//! float16 in [0, 1], `spikes` (N, T) float32 counts per 100 ms bin, `blackouts` (1, T) uint8
//! (1 = excluded), `time` (T,) and `cellarea` (1, N).

use std::fs::File;
use std::io::Read;
use std::path::{Path, PathBuf};

use half::f16;
use ndarray::{Array1, Array2, Array4, Axis};
use ndarray_npy::{
    NpzReader, NpzWriter, ReadDataError, ReadableElement, WritableElement, WriteDataError,
};
use py_literal::Value as PyValue;

/// A float16 element of a `.npy` array (ndarray-npy reads and writes the primitive types only).
#[derive(Clone, Copy, Debug, Default, PartialEq)]
#[repr(transparent)]
pub struct F16(pub f16);

impl ReadableElement for F16 {
    fn read_to_end_exact_vec<R: Read>(
        mut reader: R,
        type_desc: &PyValue,
        len: usize,
    ) -> Result<Vec<Self>, ReadDataError> {
        match type_desc {
            PyValue::String(s) if s == "<f2" => {}
            other => return Err(ReadDataError::WrongDescriptor(other.clone())),
        }
        let mut bytes = vec![0u8; 2 * len];
        reader.read_exact(&mut bytes).map_err(|e| match e.kind() {
            std::io::ErrorKind::UnexpectedEof => ReadDataError::MissingData,
            _ => ReadDataError::Io(e),
        })?;
        let extra = reader.read_to_end(&mut Vec::new())?;
        if extra > 0 {
            return Err(ReadDataError::ExtraBytes(extra));
        }
        Ok(bytes
            .chunks_exact(2)
            .map(|b| F16(f16::from_le_bytes([b[0], b[1]])))
            .collect())
    }
}

impl WritableElement for F16 {
    fn type_descriptor() -> PyValue {
        PyValue::String("<f2".into())
    }

    fn write<W: std::io::Write>(&self, mut writer: W) -> Result<(), WriteDataError> {
        writer.write_all(&self.0.to_le_bytes())?;
        Ok(())
    }

    fn write_slice<W: std::io::Write>(slice: &[Self], mut writer: W) -> Result<(), WriteDataError> {
        let bytes: Vec<u8> = slice.iter().flat_map(|v| v.0.to_le_bytes()).collect();
        writer.write_all(&bytes)?;
        Ok(())
    }
}

/// Why a session file was refused.
#[derive(Debug, thiserror::Error)]
pub enum SessionError {
    /// The file could not be opened, read or written.
    #[error("{path}: {reason}")]
    File {
        /// The file.
        path: PathBuf,
        /// What failed.
        reason: String,
    },
    /// A key is missing or holds the wrong type.
    #[error("{path}: key {key:?}: {reason} (expected {expected})")]
    Key {
        /// The file.
        path: PathBuf,
        /// The array's key.
        key: &'static str,
        /// What ndarray-npy said.
        reason: String,
        /// What the format wants there.
        expected: &'static str,
    },
    /// Arrays whose shapes do not fit together.
    #[error("{path}: key {key:?} has shape {got:?}, expected {expected}")]
    Shape {
        /// The file.
        path: PathBuf,
        /// The array's key.
        key: &'static str,
        /// Its shape.
        got: Vec<usize>,
        /// What it should be.
        expected: String,
    },
    /// A value that is NaN, infinite or out of range.
    #[error("{path}: key {key:?}: {what} at index {index} (expected {expected})")]
    Value {
        /// The file.
        path: PathBuf,
        /// The array's key.
        key: &'static str,
        /// The bad value.
        what: String,
        /// Where (flat index).
        index: usize,
        /// What values may be.
        expected: &'static str,
    },
}

/// A loaded session.
#[derive(Clone, Debug, PartialEq)]
pub struct Session {
    /// The file it came from (or goes to).
    pub path: PathBuf,
    /// Frames `[T, 1, h, w]` in [0, 1].
    pub frames: Array4<f32>,
    /// Spike counts `[N, T]`.
    pub spikes: Array2<f32>,
    /// Per bin: excluded (1) or kept (0).
    pub blackouts: Array1<u8>,
    /// Per bin: its time in seconds.
    pub time: Array1<f64>,
    /// Per neuron: its cortical area code.
    pub cellarea: Array1<f64>,
}

fn read<T: ReadableElement, D: ndarray::Dimension>(
    npz: &mut NpzReader<File>,
    path: &Path,
    key: &'static str,
    expected: &'static str,
) -> Result<ndarray::Array<T, D>, SessionError> {
    npz.by_name(key)
        .or_else(|_| npz.by_name(&format!("{key}.npy")))
        .map_err(|e| SessionError::Key {
            path: path.to_path_buf(),
            key,
            reason: e.to_string(),
            expected,
        })
}

/// Reads a 1-D or `(1, n)` array as 1-D, in f64 (time and area codes come in any float or
/// integer type numpy writes; f64 and f32 are tried).
fn read_row(
    npz: &mut NpzReader<File>,
    path: &Path,
    key: &'static str,
    expected: &'static str,
) -> Result<Array1<f64>, SessionError> {
    let as_f64 = read::<f64, ndarray::IxDyn>(npz, path, key, expected);
    let any = match as_f64 {
        Ok(a) => a,
        Err(_) => read::<f32, ndarray::IxDyn>(npz, path, key, expected)
            .or_else(|_| {
                read::<i64, ndarray::IxDyn>(npz, path, key, expected).map(|a| a.mapv(|v| v as f32))
            })?
            .mapv(f64::from),
    };
    let shape = any.shape().to_vec();
    match shape.as_slice() {
        [_] | [1, _] => Ok(Array1::from_iter(any.iter().copied())),
        _ => Err(SessionError::Shape {
            path: path.to_path_buf(),
            key,
            got: shape,
            expected: format!("({key} length) or (1, length)"),
        }),
    }
}

impl Session {
    /// Reads and checks `path`: every key present with its type, `frames` (T, 1, h, w) in
    /// [0, 1], `spikes` (N, T) finite, `blackouts` T values of 0 or 1, `time` T values,
    /// `cellarea` N values.
    pub fn load(path: &Path) -> Result<Session, SessionError> {
        let file = File::open(path).map_err(|e| SessionError::File {
            path: path.to_path_buf(),
            reason: e.to_string(),
        })?;
        let mut npz = NpzReader::new(file).map_err(|e| SessionError::File {
            path: path.to_path_buf(),
            reason: format!("not an .npz archive ({e})"),
        })?;
        let frames: Array4<F16> = read(&mut npz, path, "frames", "float16 (T, 1, 86, 155)")?;
        let spikes: Array2<f32> = read(&mut npz, path, "spikes", "float32 (N, T)")?;
        let blackouts: ndarray::ArrayD<u8> = read(&mut npz, path, "blackouts", "uint8 (1, T)")?;
        let time = read_row(&mut npz, path, "time", "float (T,)")?;
        let cellarea = read_row(&mut npz, path, "cellarea", "numbers (1, N)")?;
        let shape_err = |key, got: &[usize], expected: String| SessionError::Shape {
            path: path.to_path_buf(),
            key,
            got: got.to_vec(),
            expected,
        };
        let t = frames.shape()[0];
        if frames.shape()[1] != 1 {
            return Err(shape_err(
                "frames",
                frames.shape(),
                "(T, 1, height, width)".into(),
            ));
        }
        if spikes.shape()[1] != t {
            return Err(shape_err(
                "spikes",
                spikes.shape(),
                format!("(N, {t}): T from frames"),
            ));
        }
        let n = spikes.shape()[0];
        let blackouts = match blackouts.shape() {
            [len] | [1, len] if *len == t => Array1::from_iter(blackouts.iter().copied()),
            got => {
                return Err(shape_err(
                    "blackouts",
                    got,
                    format!("(1, {t}): T from frames"),
                ))
            }
        };
        if time.len() != t {
            return Err(shape_err(
                "time",
                &[time.len()],
                format!("({t},): T from frames"),
            ));
        }
        if cellarea.len() != n {
            return Err(shape_err(
                "cellarea",
                &[cellarea.len()],
                format!("(1, {n}): N from spikes"),
            ));
        }
        let value_err = |key, what: String, index, expected| SessionError::Value {
            path: path.to_path_buf(),
            key,
            what,
            index,
            expected,
        };
        let frames = frames.mapv(|v| v.0.to_f32());
        if let Some(i) = frames.iter().position(|v| !(0.0..=1.0).contains(v)) {
            let v = frames.iter().nth(i).unwrap();
            return Err(value_err("frames", v.to_string(), i, "numbers in [0, 1]"));
        }
        if let Some(i) = spikes.iter().position(|v| !v.is_finite()) {
            let v = spikes.iter().nth(i).unwrap();
            return Err(value_err("spikes", v.to_string(), i, "finite counts"));
        }
        if let Some(i) = blackouts.iter().position(|&v| v > 1) {
            return Err(value_err(
                "blackouts",
                blackouts[i].to_string(),
                i,
                "0 (kept) or 1 (excluded)",
            ));
        }
        Ok(Session {
            path: path.to_path_buf(),
            frames,
            spikes,
            blackouts,
            time,
            cellarea,
        })
    }

    /// Writes the session to `self.path` in the competition's format (frames as float16).
    pub fn save(&self) -> Result<(), SessionError> {
        let failed = |e: String| SessionError::File {
            path: self.path.clone(),
            reason: e,
        };
        let file = File::create(&self.path).map_err(|e| failed(e.to_string()))?;
        let mut npz = NpzWriter::new(file);
        let frames = self.frames.mapv(|v| F16(f16::from_f32(v)));
        let n = self.spikes.nrows();
        let t = self.frames.shape()[0];
        (|| {
            npz.add_array("frames", &frames)?;
            npz.add_array("spikes", &self.spikes)?;
            npz.add_array(
                "blackouts",
                &self
                    .blackouts
                    .clone()
                    .into_shape_with_order((1, t))
                    .unwrap(),
            )?;
            npz.add_array("time", &self.time)?;
            npz.add_array(
                "cellarea",
                &self.cellarea.clone().into_shape_with_order((1, n)).unwrap(),
            )?;
            npz.finish().map(|_| ())
        })()
        .map_err(|e| failed(e.to_string()))
    }

    /// Bins in the session.
    pub fn bins(&self) -> usize {
        self.frames.shape()[0]
    }

    /// The kept bins' indices (blackouts dropped first: folds and smoothing then run across
    /// the joined gaps, as the organisers' scorer does).
    pub fn kept(&self) -> Vec<usize> {
        (0..self.bins())
            .filter(|&t| self.blackouts[t] == 0)
            .collect()
    }

    /// The spikes of the kept bins, `[T_kept, N]` (time-major, as the regression wants them).
    pub fn kept_spikes(&self) -> Array2<f64> {
        let kept = self.kept();
        self.spikes.select(Axis(1), &kept).t().mapv(f64::from)
    }
}
