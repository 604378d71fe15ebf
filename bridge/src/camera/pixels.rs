//! From a camera's pixel buffer to the models' frame: gray conversion (GREY, YUYV, RGB24,
//! MJPEG), crop, quarter-turn rotation so the robot's base is at the top, and an area
//! resize to the models' side (32).
//!
//! The conversions are written here rather than taken from an imaging library because each
//! is a few lines over a raw V4L2 buffer (with its row stride); only JPEG decoding is a
//! real codec, and that is `jpeg-decoder` (which also knows Motion JPEG's implied Huffman
//! tables).

use super::CameraError;

/// The pixel layouts a capture may deliver.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum PixelFormat {
    /// 8-bit gray (V4L2 `GREY`).
    Grey,
    /// Packed 4:2:2 `Y0 U Y1 V` (V4L2 `YUYV`): the luma is every other byte.
    Yuyv,
    /// Packed 8-bit `R G B` (V4L2 `RGB3`).
    Rgb24,
    /// One JPEG image per buffer (V4L2 `MJPG` and `JPEG`).
    Mjpeg,
}

impl PixelFormat {
    /// The format of a V4L2 four-character code, if it is one we convert.
    pub fn from_fourcc(code: [u8; 4]) -> Option<Self> {
        match &code {
            b"GREY" => Some(Self::Grey),
            b"YUYV" => Some(Self::Yuyv),
            b"RGB3" => Some(Self::Rgb24),
            b"MJPG" | b"JPEG" => Some(Self::Mjpeg),
            _ => None,
        }
    }

    /// The V4L2 four-character code.
    pub fn fourcc(self) -> [u8; 4] {
        match self {
            Self::Grey => *b"GREY",
            Self::Yuyv => *b"YUYV",
            Self::Rgb24 => *b"RGB3",
            Self::Mjpeg => *b"MJPG",
        }
    }
}

/// An 8-bit gray image, row-major, row 0 at the top.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct GrayImage {
    /// Columns.
    pub width: usize,
    /// Rows.
    pub height: usize,
    /// `width * height` values.
    pub pixels: Vec<u8>,
}

/// Luma of an RGB pixel, ITU-R BT.601 weights (OpenCV's `RGB2GRAY`), rounded.
fn luma(r: u8, g: u8, b: u8) -> u8 {
    ((299 * r as u32 + 587 * g as u32 + 114 * b as u32 + 500) / 1000) as u8
}

/// Converts one captured buffer to gray. `stride` is the bytes per row (V4L2's
/// `bytesperline`; 0 means packed rows) and is ignored for MJPEG.
pub fn to_gray(
    format: PixelFormat,
    width: usize,
    height: usize,
    stride: usize,
    bytes: &[u8],
) -> Result<GrayImage, CameraError> {
    if width == 0 || height == 0 {
        return Err(CameraError::Format(format!("a {width}x{height} frame has no pixels")));
    }
    let per_pixel = match format {
        PixelFormat::Mjpeg => return decode_jpeg(width, height, bytes),
        PixelFormat::Grey => 1,
        PixelFormat::Yuyv => 2,
        PixelFormat::Rgb24 => 3,
    };
    let stride = if stride == 0 { width * per_pixel } else { stride };
    let needed = stride * (height - 1) + width * per_pixel;
    if stride < width * per_pixel || bytes.len() < needed {
        return Err(CameraError::Format(format!(
            "a {width}x{height} {format:?} frame needs {needed} bytes with {stride} per row, the buffer has {}",
            bytes.len()
        )));
    }
    let mut pixels = Vec::with_capacity(width * height);
    for row in bytes.chunks(stride).take(height) {
        let row = &row[..width * per_pixel];
        match format {
            PixelFormat::Grey => pixels.extend_from_slice(row),
            // Y0 U Y1 V: the even bytes are the luma of consecutive pixels.
            PixelFormat::Yuyv => pixels.extend(row.iter().step_by(2)),
            PixelFormat::Rgb24 => pixels.extend(row.chunks_exact(3).map(|p| luma(p[0], p[1], p[2]))),
            PixelFormat::Mjpeg => unreachable!("decoded above"),
        }
    }
    Ok(GrayImage { width, height, pixels })
}

/// Decodes one JPEG (Motion JPEG frames lack the Huffman tables; the decoder supplies the
/// standard ones) to gray and checks that it has the negotiated size.
fn decode_jpeg(width: usize, height: usize, bytes: &[u8]) -> Result<GrayImage, CameraError> {
    let mut decoder = jpeg_decoder::Decoder::new(bytes);
    let data = decoder
        .decode()
        .map_err(|e| CameraError::Format(format!("the MJPEG frame does not decode: {e}")))?;
    let info = decoder
        .info()
        .ok_or_else(|| CameraError::Format("the MJPEG frame has no header".into()))?;
    let (w, h) = (info.width as usize, info.height as usize);
    if (w, h) != (width, height) {
        return Err(CameraError::Size(format!(
            "the MJPEG frame is {w}x{h}, the capture was negotiated at {width}x{height}"
        )));
    }
    let pixels = match info.pixel_format {
        jpeg_decoder::PixelFormat::L8 => data,
        jpeg_decoder::PixelFormat::RGB24 => data.chunks_exact(3).map(|p| luma(p[0], p[1], p[2])).collect(),
        other => {
            return Err(CameraError::Format(format!(
                "MJPEG frames in {other:?} are not supported (8-bit gray or RGB only)"
            )));
        }
    };
    Ok(GrayImage { width, height, pixels })
}

/// A rectangle of the camera image, in its pixels.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Crop {
    /// Left column.
    pub x: usize,
    /// Top row.
    pub y: usize,
    /// Columns.
    pub width: usize,
    /// Rows.
    pub height: usize,
}

impl std::str::FromStr for Crop {
    type Err = String;

    /// `X,Y,W,H` in pixels, e.g. `160,0,480,480`.
    fn from_str(s: &str) -> Result<Self, String> {
        let v: Vec<usize> = s
            .split(',')
            .map(|p| p.trim().parse::<usize>())
            .collect::<Result<_, _>>()
            .map_err(|_| format!("a crop is X,Y,W,H in whole pixels, got `{s}`"))?;
        match v[..] {
            [x, y, width, height] if width > 0 && height > 0 => Ok(Self { x, y, width, height }),
            [_, _, _, _] => Err(format!("a crop needs a width and height > 0, got `{s}`")),
            _ => Err(format!("a crop is four numbers X,Y,W,H, got `{s}`")),
        }
    }
}

/// How a camera image becomes the models' frame.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Preprocess {
    /// The part of the image that shows the robot (all of it when `None`).
    pub crop: Option<Crop>,
    /// Clockwise quarter turns after the crop, so the base ends at the top (0-3).
    pub quarter_turns: u8,
    /// The models' frame side (32).
    pub side: usize,
}

impl Default for Preprocess {
    fn default() -> Self {
        Self {
            crop: None,
            quarter_turns: 0,
            side: crate::camera::FRAME_SIDE,
        }
    }
}

impl Preprocess {
    /// Crops, rotates and resizes `img` to a `side x side` frame.
    pub fn apply(&self, img: &GrayImage) -> Result<Vec<u8>, CameraError> {
        let cropped = match self.crop {
            Some(c) => crop(img, c)?,
            None => img.clone(),
        };
        let turned = (0..self.quarter_turns % 4).fold(cropped, |im, _| rotate_clockwise(&im));
        Ok(resize_area(&turned, self.side, self.side))
    }
}

fn crop(img: &GrayImage, c: Crop) -> Result<GrayImage, CameraError> {
    if c.x + c.width > img.width || c.y + c.height > img.height {
        return Err(CameraError::Size(format!(
            "the crop {}x{} at ({}, {}) does not fit the {}x{} camera image",
            c.width, c.height, c.x, c.y, img.width, img.height
        )));
    }
    let pixels = (c.y..c.y + c.height)
        .flat_map(|r| {
            img.pixels[r * img.width + c.x..r * img.width + c.x + c.width]
                .iter()
                .copied()
        })
        .collect();
    Ok(GrayImage {
        width: c.width,
        height: c.height,
        pixels,
    })
}

fn rotate_clockwise(img: &GrayImage) -> GrayImage {
    let (w, h) = (img.width, img.height);
    // Output row r, column c shows input row h-1-c, column r.
    let pixels = (0..w)
        .flat_map(|r| (0..h).map(move |c| img.pixels[(h - 1 - c) * w + r]))
        .collect();
    GrayImage {
        width: h,
        height: w,
        pixels,
    }
}

/// For each output index, the input indices it covers and their overlap weights (summing to
/// 1): the box filter of an area resize (OpenCV's `INTER_AREA` when shrinking).
fn area_weights(input: usize, output: usize) -> Vec<Vec<(usize, f64)>> {
    let scale = input as f64 / output as f64;
    (0..output)
        .map(|o| {
            let (lo, hi) = (o as f64 * scale, (o + 1) as f64 * scale);
            let first = lo.floor() as usize;
            let last = (hi.ceil() as usize).min(input);
            (first..last)
                .map(|i| {
                    let overlap = (hi.min(i as f64 + 1.0) - lo.max(i as f64)).max(0.0);
                    (i, overlap / scale)
                })
                .filter(|&(_, w)| w > 0.0)
                .collect()
        })
        .collect()
}

/// Area resize to `width x height`, separable, rounded to the nearest gray level.
pub fn resize_area(img: &GrayImage, width: usize, height: usize) -> Vec<u8> {
    let wx = area_weights(img.width, width);
    let wy = area_weights(img.height, height);
    // Rows first (to `width` columns), then columns.
    let rows: Vec<f64> = (0..img.height)
        .flat_map(|r| {
            let row = &img.pixels[r * img.width..(r + 1) * img.width];
            wx.iter()
                .map(move |ws| ws.iter().map(|&(i, w)| w * row[i] as f64).sum::<f64>())
        })
        .collect();
    wy.iter()
        .flat_map(|ws| {
            let rows = &rows;
            (0..width).map(move |c| {
                let v: f64 = ws.iter().map(|&(r, w)| w * rows[r * width + c]).sum();
                v.round().clamp(0.0, 255.0) as u8
            })
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A gray test card: a horizontal ramp plus a vertical one, every value distinct enough
    /// to catch a swapped axis.
    fn card(w: usize, h: usize) -> GrayImage {
        let pixels = (0..h)
            .flat_map(|r| (0..w).map(move |c| ((c * 3 + r * 5) % 256) as u8))
            .collect();
        GrayImage {
            width: w,
            height: h,
            pixels,
        }
    }

    #[test]
    fn yuyv_keeps_the_luma_of_every_pixel_and_honours_the_stride() {
        let img = card(6, 3);
        let stride = 6 * 2 + 4; // padded rows
        let mut buf = vec![0xEEu8; stride * 3];
        for r in 0..3 {
            for c in 0..6 {
                buf[r * stride + 2 * c] = img.pixels[r * 6 + c];
                buf[r * stride + 2 * c + 1] = if c % 2 == 0 { 90 } else { 200 }; // U, V
            }
        }
        assert_eq!(to_gray(PixelFormat::Yuyv, 6, 3, stride, &buf).unwrap(), img);
    }

    #[test]
    fn rgb_uses_the_bt601_weights() {
        let buf = [255, 0, 0, 0, 255, 0, 0, 0, 255, 10, 20, 30];
        let g = to_gray(PixelFormat::Rgb24, 4, 1, 0, &buf).unwrap();
        // 0.299 * 255, 0.587 * 255, 0.114 * 255, 0.299 * 10 + 0.587 * 20 + 0.114 * 30.
        assert_eq!(g.pixels, vec![76, 150, 29, 18]);
    }

    #[test]
    fn a_short_buffer_is_refused_with_the_sizes() {
        let e = to_gray(PixelFormat::Yuyv, 640, 480, 0, &[0u8; 1000]).unwrap_err();
        let msg = e.to_string();
        assert!(
            msg.contains("640x480") && msg.contains("614400") && msg.contains("1000"),
            "{msg}"
        );
    }

    #[test]
    fn mjpeg_frames_decode_to_the_image_that_was_encoded() {
        let img = card(48, 40);
        let mut jpeg = Vec::new();
        image::codecs::jpeg::JpegEncoder::new_with_quality(&mut jpeg, 95)
            .encode(&img.pixels, 48, 40, image::ColorType::L8)
            .unwrap();
        let back = to_gray(PixelFormat::Mjpeg, 48, 40, 0, &jpeg).unwrap();
        assert_eq!((back.width, back.height), (48, 40));
        let err = back
            .pixels
            .iter()
            .zip(&img.pixels)
            .map(|(a, b)| (*a as f64 - *b as f64).abs())
            .sum::<f64>()
            / img.pixels.len() as f64;
        assert!(err < 4.0, "mean absolute JPEG error {err} gray levels");
        // An RGB JPEG decodes to the BT.601 luma of its pixels.
        let rgb: Vec<u8> = img.pixels.iter().flat_map(|&v| [v, v / 2, 255 - v]).collect();
        let mut jpeg = Vec::new();
        image::codecs::jpeg::JpegEncoder::new_with_quality(&mut jpeg, 95)
            .encode(&rgb, 48, 40, image::ColorType::Rgb8)
            .unwrap();
        let back = to_gray(PixelFormat::Mjpeg, 48, 40, 0, &jpeg).unwrap();
        let want: Vec<u8> = rgb.chunks(3).map(|p| luma(p[0], p[1], p[2])).collect();
        let err = back
            .pixels
            .iter()
            .zip(&want)
            .map(|(a, b)| (*a as f64 - *b as f64).abs())
            .sum::<f64>()
            / want.len() as f64;
        assert!(err < 4.0, "mean absolute JPEG error {err} gray levels (RGB)");
    }

    #[test]
    fn mjpeg_of_another_size_or_garbage_is_refused() {
        let img = card(16, 16);
        let mut jpeg = Vec::new();
        image::codecs::jpeg::JpegEncoder::new(&mut jpeg)
            .encode(&img.pixels, 16, 16, image::ColorType::L8)
            .unwrap();
        let e = to_gray(PixelFormat::Mjpeg, 640, 480, 0, &jpeg).unwrap_err();
        assert!(
            matches!(e, CameraError::Size(_)) && e.to_string().contains("16x16"),
            "{e}"
        );
        let e = to_gray(PixelFormat::Mjpeg, 16, 16, 0, &[0xFF, 0xD8, 1, 2, 3]).unwrap_err();
        assert!(e.to_string().contains("does not decode"), "{e}");
    }

    #[test]
    fn area_resize_by_two_is_the_mean_of_each_block_and_keeps_a_flat_image_flat() {
        let img = card(8, 6);
        let small = resize_area(&img, 4, 3);
        for r in 0..3 {
            for c in 0..4 {
                let at = |rr: usize, cc: usize| img.pixels[rr * 8 + cc] as f64;
                let mean =
                    (at(2 * r, 2 * c) + at(2 * r, 2 * c + 1) + at(2 * r + 1, 2 * c) + at(2 * r + 1, 2 * c + 1)) / 4.0;
                assert_eq!(small[r * 4 + c], mean.round() as u8, "block ({r}, {c})");
            }
        }
        let flat = GrayImage {
            width: 37,
            height: 29,
            pixels: vec![123; 37 * 29],
        };
        assert!(resize_area(&flat, 32, 32).iter().all(|&v| v == 123));
    }

    #[test]
    fn crop_and_rotation_move_the_right_pixels() {
        let img = card(5, 4);
        let p = Preprocess {
            crop: Some(Crop {
                x: 1,
                y: 1,
                width: 3,
                height: 2,
            }),
            quarter_turns: 1,
            side: 0,
        };
        let cropped = crop(&img, p.crop.unwrap()).unwrap();
        assert_eq!(cropped.pixels[0], img.pixels[5 + 1]);
        let turned = rotate_clockwise(&cropped);
        assert_eq!((turned.width, turned.height), (2, 3));
        // Clockwise: the cropped image's bottom-left lands at the top-left.
        assert_eq!(turned.pixels[0], cropped.pixels[3]);
        assert_eq!(turned.pixels[1], cropped.pixels[0]);
        // Four quarter turns are the identity.
        let back = (0..4).fold(cropped.clone(), |im, _| rotate_clockwise(&im));
        assert_eq!(back, cropped);
        let e = crop(
            &img,
            Crop {
                x: 3,
                y: 0,
                width: 3,
                height: 1,
            },
        )
        .unwrap_err();
        assert!(e.to_string().contains("does not fit the 5x4"), "{e}");
        assert!("1,2,3".parse::<Crop>().unwrap_err().contains("four numbers"));
        assert!("1,2,0,3".parse::<Crop>().unwrap_err().contains("> 0"));
        assert!("a,2,3,4".parse::<Crop>().unwrap_err().contains("whole pixels"));
    }

    #[test]
    fn a_camera_image_becomes_a_frame_of_the_models_side() {
        let img = card(640, 480);
        let p = Preprocess {
            crop: Some(Crop {
                x: 80,
                y: 0,
                width: 480,
                height: 480,
            }),
            quarter_turns: 0,
            side: 32,
        };
        let frame = p.apply(&img).unwrap();
        assert_eq!(frame.len(), 32 * 32);
        // 15x15 blocks: the first output pixel is the mean of the crop's top-left block.
        let px = &img.pixels;
        let mean = (0..15)
            .flat_map(|r| (80..95).map(move |c| px[r * 640 + c] as f64))
            .sum::<f64>()
            / 225.0;
        assert_eq!(frame[0], mean.round() as u8);
    }
}
