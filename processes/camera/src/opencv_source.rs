//! The real source: a V4L2 camera or a video / image-sequence file, read through OpenCV's
//! `videoio::VideoCapture` and converted to 1024x768 mono8.
//!
//! This is the one module of the crate that does I/O (OpenCV opens and reads the device);
//! the clock still comes in from the caller.

use crate::source::{CaptureScene, FrameCaptureError, FrameSource};
use opencv::core::{Mat, Size, CV_8U};
use opencv::prelude::*;
use opencv::{imgproc, videoio};
use shared_types::samples::{IMAGE_BYTES, IMAGE_HEIGHT, IMAGE_WIDTH};
use std::path::PathBuf;

/// What to open.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum CaptureInput {
    /// A V4L2 device, `/dev/video<N>`.
    Device(i32),
    /// A video file, or an image sequence given as a printf pattern (`frames_%04d.png`).
    File(PathBuf),
}

impl std::fmt::Display for CaptureInput {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            CaptureInput::Device(i) => write!(f, "/dev/video{i}"),
            CaptureInput::File(p) => write!(f, "{}", p.display()),
        }
    }
}

/// Frames from OpenCV, converted to the cell's format.
pub struct OpenCvCapture {
    input: CaptureInput,
    capture: videoio::VideoCapture,
    raw: Mat,
    grey: Mat,
    frame: Mat,
    resize: bool,
    pending: bool,
}

impl std::fmt::Debug for OpenCvCapture {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("OpenCvCapture")
            .field("input", &self.input)
            .field("resize", &self.resize)
            .finish()
    }
}

impl OpenCvCapture {
    /// Opens `input` and reads its first frame, so a missing device, an unreadable file or a
    /// wrong frame size is reported before the process says it is ready. Frames of another
    /// size are scaled when `resize` is set, else rejected.
    pub fn open(input: CaptureInput, resize: bool) -> Result<OpenCvCapture, FrameCaptureError> {
        let name = input.to_string();
        let open_error = |reason: String| FrameCaptureError::Open {
            input: name.clone(),
            reason,
        };
        let capture = match &input {
            CaptureInput::Device(index) => {
                let path = format!("/dev/video{index}");
                if !std::path::Path::new(&path).exists() {
                    return Err(open_error("no such device".into()));
                }
                videoio::VideoCapture::new(*index, videoio::CAP_V4L2)
            }
            CaptureInput::File(path) => {
                let pattern = path.to_string_lossy().contains('%');
                if !pattern && !path.is_file() {
                    return Err(open_error("no such file".into()));
                }
                videoio::VideoCapture::from_file(path, videoio::CAP_ANY)
            }
        }
        .map_err(|e| open_error(e.message))?;
        if !capture.is_opened().map_err(|e| open_error(e.message))? {
            return Err(open_error(
                "OpenCV cannot read it as a camera, a video or an image sequence".into(),
            ));
        }
        let mut source = OpenCvCapture {
            input,
            capture,
            raw: Mat::default(),
            grey: Mat::default(),
            frame: Mat::default(),
            resize,
            pending: false,
        };
        if !source.read_frame()? {
            return Err(FrameCaptureError::Open {
                input: name,
                reason: "it holds no frame".into(),
            });
        }
        source.pending = true;
        Ok(source)
    }

    fn read_error(&self, reason: String) -> FrameCaptureError {
        FrameCaptureError::Read {
            input: self.input.to_string(),
            reason,
        }
    }

    /// Reads and converts one frame into `self.frame`; false at the end of the input.
    fn read_frame(&mut self) -> Result<bool, FrameCaptureError> {
        let got = self
            .capture
            .read(&mut self.raw)
            .map_err(|e| self.read_error(e.message))?;
        if !got || self.raw.empty() {
            return Ok(false);
        }
        if self.raw.depth() != CV_8U {
            return Err(self.read_error(format!("pixel depth {} is not 8 bit", self.raw.depth())));
        }
        let code = match self.raw.channels() {
            1 => None,
            3 => Some(imgproc::COLOR_BGR2GRAY),
            4 => Some(imgproc::COLOR_BGRA2GRAY),
            n => return Err(self.read_error(format!("{n} channels"))),
        };
        let grey = match code {
            Some(code) => {
                imgproc::cvt_color_def(&self.raw, &mut self.grey, code)
                    .map_err(|e| self.read_error(e.message))?;
                &self.grey
            }
            None => &self.raw,
        };
        let (width, height) = (grey.cols(), grey.rows());
        if (width, height) == (IMAGE_WIDTH as i32, IMAGE_HEIGHT as i32) {
            grey.copy_to(&mut self.frame)
                .map_err(|e| self.read_error(e.message))?;
        } else if self.resize {
            let size = Size::new(IMAGE_WIDTH as i32, IMAGE_HEIGHT as i32);
            imgproc::resize(grey, &mut self.frame, size, 0.0, 0.0, imgproc::INTER_AREA)
                .map_err(|e| self.read_error(e.message))?;
        } else {
            return Err(FrameCaptureError::WrongSize {
                input: self.input.to_string(),
                width,
                height,
            });
        }
        Ok(true)
    }
}

impl FrameSource for OpenCvCapture {
    fn paced_by_caller(&self) -> bool {
        matches!(self.input, CaptureInput::File(_))
    }

    fn needs_truth(&self) -> bool {
        false
    }

    fn grab(&mut self, clock: &dyn Fn() -> u64) -> Result<Option<u64>, FrameCaptureError> {
        if !std::mem::take(&mut self.pending) && !self.read_frame()? {
            return match self.input {
                CaptureInput::File(_) => Ok(None),
                CaptureInput::Device(_) => {
                    Err(self.read_error("the device delivered no frame".into()))
                }
            };
        }
        Ok(Some(clock()))
    }

    fn prepare(&mut self, _scene: &CaptureScene<'_>) -> Result<(), FrameCaptureError> {
        Ok(())
    }

    fn write(&mut self, pixels: &mut [u8; IMAGE_BYTES]) {
        // `frame` is a continuous 1024x768 CV_8UC1 Mat (copy_to and resize allocate it so).
        match self.frame.data_bytes() {
            Ok(bytes) if bytes.len() == IMAGE_BYTES => pixels.copy_from_slice(bytes),
            _ => pixels.fill(0),
        }
    }
}
