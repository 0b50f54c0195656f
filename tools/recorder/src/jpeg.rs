//! The camera's frames as JPEG, through OpenCV's `imencode` and `imdecode`: a
//! rendered 1024x768 mono8 frame with its sensor noise is about 60 KB at quality 75 against
//! 786 KB raw, and screw vision finds the same insertions on the decoded frame
//! (docs/src/design-notes.md, "JPEG in recordings").

use opencv::core::{Mat, Vector};
use opencv::imgcodecs::{self, IMREAD_GRAYSCALE, IMWRITE_JPEG_QUALITY};
use opencv::prelude::*;
use shared_types::samples::{encoding, CameraImage, IMAGE_BYTES, IMAGE_HEIGHT, IMAGE_WIDTH};

/// Why a frame could not be encoded or decoded.
#[derive(Debug, thiserror::Error)]
pub enum JpegError {
    /// The frame's size fields disagree with a mono8 1024x768 frame.
    #[error("camera frame is {width}x{height} stride {stride} encoding {encoding}, not a mono8 1024x768 frame")]
    Geometry {
        /// Width [px].
        width: u32,
        /// Height [px].
        height: u32,
        /// Stride [bytes].
        stride: u32,
        /// Pixel encoding.
        encoding: u32,
    },
    /// OpenCV refused the bytes or the frame.
    #[error("OpenCV: {0}")]
    OpenCv(String),
    /// The JPEG holds an image of another size.
    #[error(
        "the JPEG holds a {width}x{height} image with {channels} channel(s), not mono8 1024x768"
    )]
    DecodedSize {
        /// Width [px].
        width: i32,
        /// Height [px].
        height: i32,
        /// Channels.
        channels: i32,
    },
}

impl From<opencv::Error> for JpegError {
    fn from(e: opencv::Error) -> Self {
        JpegError::OpenCv(e.message)
    }
}

/// Checks that `image` is the mono8 1024x768 frame its pixels hold.
pub fn check_geometry(image: &CameraImage) -> Result<(), JpegError> {
    let (w, h, stride) = (image.width, image.height, image.stride);
    let mono8 = w as usize == IMAGE_WIDTH
        && h as usize == IMAGE_HEIGHT
        && stride == w
        && image.encoding == encoding::MONO8;
    match mono8 {
        true => Ok(()),
        false => Err(JpegError::Geometry {
            width: w,
            height: h,
            stride,
            encoding: image.encoding,
        }),
    }
}

/// A reusable JPEG encoder at one quality.
#[derive(Debug)]
pub struct JpegEncoder {
    params: Vector<i32>,
    out: Vector<u8>,
}

impl JpegEncoder {
    /// An encoder at `quality` (1..=100; the config checks 30..=100).
    pub fn new(quality: u8) -> JpegEncoder {
        JpegEncoder {
            params: Vector::from_slice(&[IMWRITE_JPEG_QUALITY, i32::from(quality.clamp(1, 100))]),
            out: Vector::new(),
        }
    }

    /// Encodes the frame's pixels; the bytes stay valid until the next call.
    pub fn encode(&mut self, image: &CameraImage) -> Result<&[u8], JpegError> {
        check_geometry(image)?;
        let mat = Mat::new_rows_cols_with_data(
            IMAGE_HEIGHT as i32,
            IMAGE_WIDTH as i32,
            &image.pixels[..],
        )?;
        if !imgcodecs::imencode(".jpg", &mat, &mut self.out, &self.params)? {
            return Err(JpegError::OpenCv("imencode wrote nothing".into()));
        }
        Ok(self.out.as_slice())
    }
}

/// Decodes JPEG bytes into `pixels`, which must be one mono8 1024x768 frame.
pub fn decode_into(jpeg: &[u8], pixels: &mut [u8; IMAGE_BYTES]) -> Result<(), JpegError> {
    let buf = Vector::<u8>::from_slice(jpeg);
    let mat = imgcodecs::imdecode(&buf, IMREAD_GRAYSCALE)?;
    let (width, height, channels) = (mat.cols(), mat.rows(), mat.channels());
    if width as usize != IMAGE_WIDTH || height as usize != IMAGE_HEIGHT || channels != 1 {
        return Err(JpegError::DecodedSize {
            width,
            height,
            channels,
        });
    }
    pixels.copy_from_slice(&mat.data_bytes()?[..IMAGE_BYTES]);
    Ok(())
}

/// Sends the frame's pixels through JPEG at `quality` and back: what screw vision sees when
/// it runs on a compressed recording (`cell eval recording --jpeg-quality`).
pub fn round_trip(encoder: &mut JpegEncoder, image: &mut CameraImage) -> Result<(), JpegError> {
    let bytes = encoder.encode(image)?.to_vec();
    decode_into(&bytes, &mut image.pixels)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn frame() -> Box<CameraImage> {
        let mut f: Box<CameraImage> = bytemuck::zeroed_box();
        f.width = IMAGE_WIDTH as u32;
        f.height = IMAGE_HEIGHT as u32;
        f.stride = IMAGE_WIDTH as u32;
        f.encoding = encoding::MONO8;
        // A dark hole on a bright flank, with deterministic noise.
        let mut state = 12345u32;
        for (i, p) in f.pixels.iter_mut().enumerate() {
            let (x, y) = ((i % IMAGE_WIDTH) as f64, (i / IMAGE_WIDTH) as f64);
            let inside = (x - 500.0).hypot(y - 400.0) < 30.0;
            state = state.wrapping_mul(1_103_515_245).wrapping_add(12345);
            let noise = ((state >> 16) % 9) as i32 - 4;
            *p = ((if inside { 40 } else { 180 }) + noise) as u8;
        }
        f
    }

    #[test]
    fn a_frame_survives_the_round_trip_within_the_noise() {
        let original = frame();
        let mut encoder = JpegEncoder::new(75);
        let size = encoder.encode(&original).unwrap().len();
        assert!(size > 1000 && size < IMAGE_BYTES / 4, "{size} bytes");
        let mut decoded = original.clone();
        round_trip(&mut encoder, &mut decoded).unwrap();
        let mean_error: f64 = original
            .pixels
            .iter()
            .zip(decoded.pixels.iter())
            .map(|(a, b)| (i32::from(*a) - i32::from(*b)).abs() as f64)
            .sum::<f64>()
            / IMAGE_BYTES as f64;
        assert!(mean_error < 4.0, "mean error {mean_error}");
        assert_ne!(original.pixels[..], decoded.pixels[..], "JPEG is lossy");
    }

    #[test]
    fn bad_frames_and_bytes_are_refused() {
        let mut bad = frame();
        bad.stride = 100;
        let err = JpegEncoder::new(75).encode(&bad).unwrap_err().to_string();
        assert!(err.contains("stride 100"), "{err}");
        let mut scratch = frame();
        assert!(decode_into(b"not a jpeg", &mut scratch.pixels).is_err());
        let small = Mat::new_rows_cols_with_default(8, 8, opencv::core::CV_8UC1, 0.into()).unwrap();
        let mut out = Vector::new();
        imgcodecs::imencode(".jpg", &small, &mut out, &Vector::new()).unwrap();
        let err = decode_into(out.as_slice(), &mut scratch.pixels)
            .unwrap_err()
            .to_string();
        assert!(err.contains("8x8"), "{err}");
    }
}
