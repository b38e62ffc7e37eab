//! Component arrays built straight from flat buffers (no per-instance rerun
//! objects): 2D points, 2D line strips, strings, in the arrow types rerun's
//! own components use (`Vec2D`, `LineStrip2D`, `Text`).

use std::sync::Arc;

use rerun::external::arrow::array::{ArrayRef, FixedSizeListArray, Float32Array, ListArray};
use rerun::external::arrow::buffer::{Buffer, OffsetBuffer, ScalarBuffer};
use rerun::external::arrow::datatypes::DataType;
use rerun::external::arrow::error::ArrowError;
use rerun::Loggable;

/// Why an array could not be built.
#[derive(Debug, thiserror::Error)]
pub enum ArrowBuildError {
    #[error("arrow: {0}")]
    Arrow(#[from] ArrowError),
    #[error("unexpected arrow type of rerun's {what}: {datatype}")]
    Type {
        what: &'static str,
        datatype: String,
    },
    #[error("more than i32::MAX {0} in one chunk")]
    TooMany(&'static str),
}

/// An `i32` offset (arrow's list and string offsets).
pub fn offset(n: usize, what: &'static str) -> Result<i32, ArrowBuildError> {
    i32::try_from(n).map_err(|_| ArrowBuildError::TooMany(what))
}

/// `[N]` 2D points (`Vec2D`: `FixedSizeList<2, Float32>`) of `xy: [N * 2]`
/// (x, y interleaved).
pub fn points_array(xy: Vec<f32>) -> Result<FixedSizeListArray, ArrowBuildError> {
    let datatype = rerun::datatypes::Vec2D::arrow_datatype();
    let DataType::FixedSizeList(field, 2) = &datatype else {
        return Err(ArrowBuildError::Type {
            what: "Vec2D",
            datatype: datatype.to_string(),
        });
    };
    Ok(FixedSizeListArray::try_new(
        field.clone(),
        2,
        Arc::new(Float32Array::from(xy)),
        None,
    )?)
}

/// `[S]` 2D line strips (`LineStrip2D`: `List<Vec2D>`) of `xy: [P * 2]`,
/// strip `s` being points `offsets[s] .. offsets[s + 1]` (`offsets: [S + 1]`,
/// from 0).
pub fn strips_array(xy: Vec<f32>, offsets: Vec<i32>) -> Result<ArrayRef, ArrowBuildError> {
    let datatype = rerun::components::LineStrip2D::arrow_datatype();
    let DataType::List(field) = &datatype else {
        return Err(ArrowBuildError::Type {
            what: "LineStrip2D",
            datatype: datatype.to_string(),
        });
    };
    let points = points_array(xy)?;
    let offsets = OffsetBuffer::new(ScalarBuffer::from(offsets));
    Ok(Arc::new(ListArray::try_new(
        field.clone(),
        offsets,
        Arc::new(points),
        None,
    )?))
}

/// Strings appended one after the other, for a `Utf8` array.
#[derive(Debug, Clone)]
pub struct Strings {
    bytes: String,
    /// `[N + 1]` where each string starts in `bytes`, from 0.
    offsets: Vec<i32>,
}

impl Default for Strings {
    fn default() -> Self {
        Strings {
            bytes: String::new(),
            offsets: vec![0],
        }
    }
}

impl Strings {
    pub fn push(&mut self, s: &str) -> Result<(), ArrowBuildError> {
        self.bytes.push_str(s);
        self.offsets.push(offset(self.bytes.len(), "string bytes")?);
        Ok(())
    }

    /// The `Utf8` array (rerun's `Text`).
    pub fn into_array(self) -> Result<ArrayRef, ArrowBuildError> {
        let offsets = OffsetBuffer::new(ScalarBuffer::from(self.offsets));
        let values = Buffer::from(self.bytes.into_bytes());
        Ok(Arc::new(
            rerun::external::arrow::array::StringArray::try_new(offsets, values, None)?,
        ))
    }
}

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used)]
    use super::*;
    use rerun::external::arrow::array::{Array, AsArray};

    #[test]
    fn arrays_have_the_types_rerun_serializes_to() {
        let strips = [vec![[0.0f32, 1.0], [2.0, 3.0]], vec![[4.0, 5.0]]];
        let mine = strips_array(vec![0.0, 1.0, 2.0, 3.0, 4.0, 5.0], vec![0, 2, 3]).unwrap();
        let theirs = rerun::components::LineStrip2D::to_arrow(
            strips
                .iter()
                .map(|s| rerun::components::LineStrip2D::from_iter(s.iter().copied())),
        )
        .unwrap();
        assert_eq!(mine.data_type(), theirs.data_type());
        assert_eq!(mine.to_data(), theirs.to_data());

        let mut s = Strings::default();
        s.push("a0").unwrap();
        s.push("").unwrap();
        s.push("car.7").unwrap();
        let a = s.into_array().unwrap();
        let theirs = rerun::components::Text::to_arrow(
            ["a0", "", "car.7"].map(rerun::components::Text::from),
        )
        .unwrap();
        assert_eq!(a.data_type(), theirs.data_type());
        let got: Vec<&str> = a.as_string::<i32>().iter().flatten().collect();
        assert_eq!(got, ["a0", "", "car.7"]);
    }
}
