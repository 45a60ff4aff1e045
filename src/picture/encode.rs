//! Canvases to files: indexed PNG (one picture) and animated GIF (a tracklet), both with the
//! fixed palette.

use super::canvas::{Canvas, PALETTE};
use crate::error::{Error, Result};

fn palette_bytes() -> Vec<u8> {
    PALETTE.iter().flatten().copied().collect()
}

fn encoding_error(what: &str, e: impl std::fmt::Display) -> Error {
    Error::InvalidArgument(format!("cannot encode the {what}: {e}"))
}

/// The canvas as an indexed-colour PNG.
pub fn encode_png(canvas: &Canvas) -> Result<Vec<u8>> {
    let mut out = Vec::new();
    {
        let mut encoder = png::Encoder::new(&mut out, canvas.width as u32, canvas.height as u32);
        encoder.set_color(png::ColorType::Indexed);
        encoder.set_depth(png::BitDepth::Eight);
        encoder.set_palette(palette_bytes());
        let mut writer = encoder
            .write_header()
            .map_err(|e| encoding_error("PNG", e))?;
        writer
            .write_image_data(&canvas.pixels)
            .map_err(|e| encoding_error("PNG", e))?;
    }
    Ok(out)
}

/// The canvases as an animated GIF looping forever, `delay_cs` hundredths of a second a frame.
/// All frames must have the first one's size.
pub fn encode_gif(frames: &[Canvas], delay_cs: u16) -> Result<Vec<u8>> {
    let Some(first) = frames.first() else {
        return Err(Error::InvalidArgument(
            "a GIF needs at least one frame".into(),
        ));
    };
    let (w, h) = (dimension(first.width)?, dimension(first.height)?);
    let mut out = Vec::new();
    {
        let mut encoder = gif::Encoder::new(&mut out, w, h, &palette_bytes())
            .map_err(|e| encoding_error("GIF", e))?;
        encoder
            .set_repeat(gif::Repeat::Infinite)
            .map_err(|e| encoding_error("GIF", e))?;
        for canvas in frames {
            if (canvas.width, canvas.height) != (first.width, first.height) {
                return Err(Error::InvalidArgument(format!(
                    "GIF frames differ in size: {}×{} after {}×{}",
                    canvas.width, canvas.height, first.width, first.height
                )));
            }
            let mut frame = gif::Frame::from_indexed_pixels(w, h, canvas.pixels.clone(), None);
            frame.delay = delay_cs;
            encoder
                .write_frame(&frame)
                .map_err(|e| encoding_error("GIF", e))?;
        }
    }
    Ok(out)
}

fn dimension(px: usize) -> Result<u16> {
    u16::try_from(px).map_err(|_| Error::InvalidArgument(format!("{px} px is too large for a GIF")))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn png_and_gif_decode_back_to_the_canvas_colours() {
        let mut c = Canvas::new(8, 4, 0);
        c.set(3, 1, 11);
        let png_bytes = encode_png(&c).expect("png");
        let mut decoder = png::Decoder::new(std::io::Cursor::new(png_bytes));
        decoder.set_transformations(png::Transformations::EXPAND);
        let mut reader = decoder.read_info().expect("header");
        let mut rgb = vec![0; reader.output_buffer_size().expect("size")];
        reader.next_frame(&mut rgb).expect("frame");
        assert_eq!(rgb, c.to_rgb());

        let gif_bytes = encode_gif(&[c.clone(), Canvas::new(8, 4, 10)], 10).expect("gif");
        let mut options = gif::DecodeOptions::new();
        options.set_color_output(gif::ColorOutput::Indexed);
        let mut decoder = options
            .read_info(std::io::Cursor::new(gif_bytes))
            .expect("gif header");
        let mut frames = Vec::new();
        while let Some(frame) = decoder.read_next_frame().expect("frame") {
            frames.push(frame.buffer.to_vec());
        }
        assert_eq!(frames, vec![c.pixels, vec![10; 32]]);
        assert!(encode_gif(&[Canvas::new(8, 4, 0), Canvas::new(4, 4, 0)], 10).is_err());
    }
}
