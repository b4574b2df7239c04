//! Reading the PNG files of a scene folder: RGB8 colour (RGBA, grey and palette are
//! converted), 16-bit grey depth, and header-only size checks.

use std::fs::File;
use std::io::BufReader;
use std::path::Path;

use super::{format_error, io_error};
use crate::{CameraError, ColorImage, DepthImage};

fn open_reader(
    path: &Path,
    transformations: png::Transformations,
) -> Result<png::Reader<BufReader<File>>, CameraError> {
    let file = File::open(path).map_err(|e| io_error(path, e))?;
    let mut decoder = png::Decoder::new(BufReader::new(file));
    decoder.set_transformations(transformations);
    decoder
        .read_info()
        .map_err(|e| format_error(path, format!("not a readable PNG: {e}")))
}

/// Width, height, colour type and bit depth from the PNG header, without decoding pixels.
pub(crate) fn png_header(path: &Path) -> Result<(u32, u32, png::ColorType, png::BitDepth), CameraError> {
    let reader = open_reader(path, png::Transformations::IDENTITY)?;
    let info = reader.info();
    Ok((info.width, info.height, info.color_type, info.bit_depth))
}

fn decode(
    path: &Path,
    transformations: png::Transformations,
) -> Result<(png::OutputInfo, Vec<u8>), CameraError> {
    let mut reader = open_reader(path, transformations)?;
    let mut buf = vec![0u8; reader.output_buffer_size()];
    let info = reader
        .next_frame(&mut buf)
        .map_err(|e| format_error(path, format!("PNG pixel data: {e}")))?;
    buf.truncate(info.buffer_size());
    Ok((info, buf))
}

/// Reads a colour PNG as RGB8. Palette and low-bit grey are expanded, 16-bit channels cut to
/// their high byte, alpha dropped, grey replicated into R, G and B.
pub(crate) fn read_color_png(path: &Path) -> Result<ColorImage, CameraError> {
    let (info, buf) = decode(
        path,
        png::Transformations::EXPAND | png::Transformations::STRIP_16,
    )?;
    if info.bit_depth != png::BitDepth::Eight {
        return Err(format_error(
            path,
            format!(
                "colour PNG decodes to {:?} bits a channel, expected 8",
                info.bit_depth
            ),
        ));
    }
    let n = info.width as usize * info.height as usize;
    let channels = match info.color_type {
        png::ColorType::Rgb => 3,
        png::ColorType::Rgba => 4,
        png::ColorType::Grayscale => 1,
        png::ColorType::GrayscaleAlpha => 2,
        png::ColorType::Indexed => {
            return Err(format_error(path, "palette PNG was not expanded to RGB"));
        }
    };
    let line = info.line_size;
    let row_bytes = info.width as usize * channels;
    if line < row_bytes || buf.len() < line * info.height as usize {
        return Err(format_error(path, "PNG decoder returned a short buffer"));
    }
    let mut data = Vec::with_capacity(n * 3);
    for row in buf.chunks(line).take(info.height as usize) {
        for px in row[..row_bytes].chunks_exact(channels) {
            match channels {
                3 | 4 => data.extend_from_slice(&px[..3]),
                _ => data.extend_from_slice(&[px[0], px[0], px[0]]),
            }
        }
    }
    Ok(ColorImage {
        width: info.width,
        height: info.height,
        data,
    })
}

/// Reads a 16-bit grey depth PNG (big-endian samples, as PNG stores them) in units of
/// `scale_m` metres.
pub(crate) fn read_depth_png(path: &Path, scale_m: f32) -> Result<DepthImage, CameraError> {
    let (info, buf) = decode(path, png::Transformations::IDENTITY)?;
    if info.color_type != png::ColorType::Grayscale || info.bit_depth != png::BitDepth::Sixteen {
        return Err(format_error(
            path,
            format!(
                "depth PNG is {:?} with {:?} bits, expected 16-bit grayscale",
                info.color_type, info.bit_depth
            ),
        ));
    }
    let row_bytes = info.width as usize * 2;
    let line = info.line_size;
    if line < row_bytes || buf.len() < line * info.height as usize {
        return Err(format_error(path, "PNG decoder returned a short buffer"));
    }
    let mut data = Vec::with_capacity(info.width as usize * info.height as usize);
    for row in buf.chunks(line).take(info.height as usize) {
        data.extend(
            row[..row_bytes]
                .chunks_exact(2)
                .map(|b| u16::from_be_bytes([b[0], b[1]])),
        );
    }
    Ok(DepthImage {
        width: info.width,
        height: info.height,
        data,
        scale_m,
    })
}
