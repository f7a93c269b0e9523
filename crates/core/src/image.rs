//! PNG images: grayscale masks and RGB renders written to files or memory, binary masks read.

/// Writes a grayscale 8-bit PNG from values in [0, 1].
pub fn write_gray_png(
    path: &std::path::Path,
    width: u32,
    height: u32,
    values: &[f32],
) -> std::io::Result<()> {
    let bytes: Vec<u8> = values
        .iter()
        .map(|v| (v.clamp(0.0, 1.0) * 255.0).round() as u8)
        .collect();
    write_png(path, width, height, png::ColorType::Grayscale, &bytes)
}

/// Writes an RGB 8-bit PNG from values in [0, 1].
pub fn write_rgb_png(
    path: &std::path::Path,
    width: u32,
    height: u32,
    values: &[[f32; 3]],
) -> std::io::Result<()> {
    let bytes: Vec<u8> = values
        .iter()
        .flat_map(|c| c.map(|v| (v.clamp(0.0, 1.0) * 255.0).round() as u8))
        .collect();
    write_png(path, width, height, png::ColorType::Rgb, &bytes)
}

fn write_png(
    path: &std::path::Path,
    width: u32,
    height: u32,
    colour: png::ColorType,
    bytes: &[u8],
) -> std::io::Result<()> {
    let file = std::io::BufWriter::new(std::fs::File::create(path)?);
    encode_png(file, width, height, colour, bytes)
}

/// A grayscale 8-bit PNG from values in [0, 1], in memory.
pub fn gray_png_bytes(width: u32, height: u32, values: &[f32]) -> std::io::Result<Vec<u8>> {
    let bytes: Vec<u8> = values
        .iter()
        .map(|v| (v.clamp(0.0, 1.0) * 255.0).round() as u8)
        .collect();
    let mut out = Vec::new();
    encode_png(&mut out, width, height, png::ColorType::Grayscale, &bytes)?;
    Ok(out)
}

/// An RGB 8-bit PNG from values in [0, 1], in memory.
pub fn rgb_png_bytes(width: u32, height: u32, values: &[[f32; 3]]) -> std::io::Result<Vec<u8>> {
    let bytes: Vec<u8> = values
        .iter()
        .flat_map(|c| c.map(|v| (v.clamp(0.0, 1.0) * 255.0).round() as u8))
        .collect();
    let mut out = Vec::new();
    encode_png(&mut out, width, height, png::ColorType::Rgb, &bytes)?;
    Ok(out)
}

fn encode_png<W: std::io::Write>(
    file: W,
    width: u32,
    height: u32,
    colour: png::ColorType,
    bytes: &[u8],
) -> std::io::Result<()> {
    let mut enc = png::Encoder::new(file, width, height);
    enc.set_color(colour);
    enc.set_depth(png::BitDepth::Eight);
    let mut w = enc.write_header().map_err(std::io::Error::other)?;
    w.write_image_data(bytes).map_err(std::io::Error::other)?;
    w.finish().map_err(std::io::Error::other)
}

/// Reads an 8-bit grayscale (or RGB/RGBA, first channel) PNG as booleans `value > 127`.
pub fn read_binary_png(path: &std::path::Path) -> Result<(u32, u32, Vec<bool>), String> {
    let file = std::fs::File::open(path).map_err(|e| format!("{}: {e}", path.display()))?;
    let mut decoder = png::Decoder::new(std::io::BufReader::new(file));
    decoder.set_transformations(png::Transformations::EXPAND | png::Transformations::STRIP_16);
    let mut reader = decoder
        .read_info()
        .map_err(|e| format!("{}: {e}", path.display()))?;
    let size = reader
        .output_buffer_size()
        .ok_or_else(|| format!("{}: image too large", path.display()))?;
    let mut buf = vec![0u8; size];
    let info = reader
        .next_frame(&mut buf)
        .map_err(|e| format!("{}: {e}", path.display()))?;
    let channels = info.color_type.samples();
    let px = (info.width * info.height) as usize;
    let mask = (0..px)
        .map(|i| buf.get(i * channels).is_some_and(|&v| v > 127))
        .collect();
    Ok((info.width, info.height, mask))
}
