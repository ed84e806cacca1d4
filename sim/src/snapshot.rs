//! Pictures of what the arenas see: a PNG contact sheet of every tile, a GIF of one episode.

use std::path::Path;

use image::{GrayImage, Luma};

/// Lays the frames out in a grid with a 2-pixel white gutter.
pub fn contact_sheet(frames: &[u8], width: u32, height: u32) -> GrayImage {
    let frame_bytes = (width * height) as usize;
    let n = frames.len() / frame_bytes;
    let cols = (n as f64).sqrt().ceil().max(1.0) as u32;
    let rows = (n as u32).div_ceil(cols);
    let gutter = 2;
    let mut sheet = GrayImage::from_pixel(
        cols * (width + gutter) + gutter,
        rows * (height + gutter) + gutter,
        Luma([255]),
    );
    for (i, frame) in frames.chunks_exact(frame_bytes).enumerate() {
        let (cx, cy) = (i as u32 % cols, i as u32 / cols);
        let (ox, oy) = (
            gutter + cx * (width + gutter),
            gutter + cy * (height + gutter),
        );
        for (y, row) in frame.chunks_exact(width as usize).enumerate() {
            for (x, &v) in row.iter().enumerate() {
                sheet.put_pixel(ox + x as u32, oy + y as u32, Luma([v]));
            }
        }
    }
    sheet
}

/// Writes a sequence of grey frames (`width·height` bytes each, back to back) as an
/// animated GIF, `delay_ms` per frame, scaled up `scale` times so it can be looked at.
pub fn write_gif(
    path: &Path,
    frames: &[u8],
    width: u32,
    height: u32,
    scale: u32,
    delay_ms: u32,
) -> image::ImageResult<()> {
    use image::codecs::gif::{GifEncoder, Repeat};
    use image::{Delay, Frame, Rgba, RgbaImage};
    let file = std::fs::File::create(path)?;
    let mut encoder = GifEncoder::new_with_speed(file, 10);
    encoder.set_repeat(Repeat::Infinite)?;
    for frame in frames.chunks_exact((width * height) as usize) {
        let img = RgbaImage::from_fn(width * scale, height * scale, |x, y| {
            let v = frame[((y / scale) * width + x / scale) as usize];
            Rgba([v, v, v, 255])
        });
        encoder.encode_frame(Frame::from_parts(
            img,
            0,
            0,
            Delay::from_numer_denom_ms(delay_ms, 1),
        ))?;
    }
    Ok(())
}
