//! Image decoding with limits: the format is sniffed from the bytes (PNG or JPEG), and the
//! header's dimensions are checked against the pixel limit before any pixel is decoded, so a
//! decompression bomb is refused without allocating it.

use std::borrow::Cow;
use std::io::Cursor;

use image::metadata::Orientation;
use image::{DynamicImage, ImageFormat, ImageReader};

use super::InputError;
use crate::frame::RgbFrame;

/// What an image's header says, read without decoding a pixel.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Header {
    /// Width in pixels.
    pub width: u32,
    /// Height in pixels.
    pub height: u32,
    /// Bytes per pixel of the format it decodes to (before the conversion to RGB8).
    pub decoded_bytes_per_pixel: u64,
}

impl Header {
    /// Bytes decoding the image to RGB8 allocates at its peak: the decoded pixels, and the RGB8
    /// copy when the format is not RGB8 already.
    pub fn decode_bytes(&self) -> u64 {
        let px = self.width as u64 * self.height as u64;
        px * self.decoded_bytes_per_pixel + if self.decoded_bytes_per_pixel == 3 { 0 } else { px * 3 }
    }

    /// Bytes the decoded RGB8 frame keeps.
    pub fn frame_bytes(&self) -> u64 {
        self.width as u64 * self.height as u64 * 3
    }
}

/// PNG chunks that hold zlib-compressed metadata (an ICC profile, compressed and international
/// text): nothing here reads them, and a few kilobytes of one can inflate to gigabytes.
const COMPRESSED_METADATA: [&[u8; 4]; 3] = [b"iCCP", b"zTXt", b"iTXt"];

/// The PNG without its compressed metadata chunks (borrowed as it is when it has none, and for
/// anything that is not a well-formed PNG chunk sequence, which the decoder then refuses), so
/// that no decoding pass can inflate a metadata bomb, whatever its memory limit.
pub fn without_compressed_metadata(bytes: &[u8]) -> Cow<'_, [u8]> {
    const SIGNATURE: &[u8] = b"\x89PNG\r\n\x1a\n";
    if !bytes.starts_with(SIGNATURE) {
        return Cow::Borrowed(bytes);
    }
    // Every chunk as (start, end, dropped): length, type, data, CRC.
    let mut chunks = Vec::new();
    let mut at = SIGNATURE.len();
    while at + 12 <= bytes.len() {
        let len = u32::from_be_bytes([bytes[at], bytes[at + 1], bytes[at + 2], bytes[at + 3]]) as usize;
        let Some(end) = at.checked_add(12 + len).filter(|&e| e <= bytes.len()) else { break };
        let kind = &bytes[at + 4..at + 8];
        chunks.push((at, end, COMPRESSED_METADATA.iter().any(|m| kind == &m[..])));
        at = end;
        if kind == b"IEND" {
            break;
        }
    }
    // What follows the last whole chunk: a truncated chunk, dropped too if it is one of those.
    let tail_dropped = bytes.get(at + 4..at + 8).is_some_and(|kind| COMPRESSED_METADATA.iter().any(|m| kind == &m[..]));
    if !tail_dropped && !chunks.iter().any(|c| c.2) {
        return Cow::Borrowed(bytes);
    }
    let mut out = Vec::with_capacity(bytes.len());
    out.extend_from_slice(&bytes[..SIGNATURE.len()]);
    for &(start, end, dropped) in &chunks {
        if !dropped {
            out.extend_from_slice(&bytes[start..end]);
        }
    }
    if !tail_dropped {
        out.extend_from_slice(&bytes[at.min(bytes.len())..]);
    }
    Cow::Owned(out)
}

/// Whether a JPEG's bytes reach its end-of-image marker: the segments are walked by their lengths
/// (so an embedded thumbnail's own marker is skipped with its segment) and each scan's
/// entropy-coded data to the marker that ends it. The decoder fills a cut-off scan with grey
/// without an error, so a frame cut short on a lossy link would otherwise be answered as a
/// scene with the object absent. Bytes after the marker (a camera's trailer) are allowed.
pub fn jpeg_is_whole(bytes: &[u8]) -> bool {
    let mut at = 2; // past the start-of-image marker
    loop {
        // Markers may be padded with any number of 0xFF bytes.
        while bytes.get(at) == Some(&0xFF) && bytes.get(at + 1) == Some(&0xFF) {
            at += 1;
        }
        let (Some(&0xFF), Some(&kind)) = (bytes.get(at), bytes.get(at + 1)) else { return false };
        at += 2;
        match kind {
            0xD9 => return true,
            // Standalone markers: no length follows.
            0x01 | 0xD0..=0xD7 => continue,
            _ => {}
        }
        let Some(len) = bytes.get(at..at + 2).map(|l| u16::from_be_bytes([l[0], l[1]]) as usize) else { return false };
        at += len;
        if kind == 0xDA {
            // The scan's data runs to the first marker that is neither a stuffed 0xFF nor a restart.
            loop {
                let Some(i) = bytes.get(at..).and_then(|rest| rest.iter().position(|&b| b == 0xFF)) else { return false };
                at += i;
                match bytes.get(at + 1) {
                    None => return false,
                    Some(0x00 | 0xD0..=0xD7) => at += 2,
                    Some(_) => break,
                }
            }
        }
    }
}

/// Reads a PNG or JPEG header (under the header pass's small memory limit) and refuses anything
/// that is not PNG or JPEG or has more than `max_pixels`.
pub fn header(bytes: &[u8], max_pixels: u64) -> Result<Header, InputError> {
    if bytes.is_empty() {
        return Err(InputError::EmptyImage);
    }
    let bytes = &*without_compressed_metadata(bytes);
    let mut reader = ImageReader::new(Cursor::new(bytes)).with_guessed_format().map_err(|e| InputError::InvalidImage(e.to_string()))?;
    reader.limits(header_limits());
    match reader.format() {
        Some(ImageFormat::Png | ImageFormat::Jpeg) => {}
        Some(other) => return Err(InputError::InvalidImage(format!("{other:?} images are not supported; send PNG or JPEG"))),
        None => return Err(InputError::InvalidImage("unrecognised format; send PNG or JPEG".into())),
    }
    let decoder = reader.into_decoder().map_err(|e| InputError::InvalidImage(e.to_string()))?;
    let (width, height) = image::ImageDecoder::dimensions(&decoder);
    let pixels = width as u64 * height as u64;
    if pixels > max_pixels {
        return Err(InputError::ImageTooLarge { width, height, pixels, limit: max_pixels });
    }
    Ok(Header { width, height, decoded_bytes_per_pixel: image::ImageDecoder::color_type(&decoder).bytes_per_pixel() as u64 })
}

/// Decodes PNG or JPEG bytes into RGB8, refusing anything over `max_pixels`, and turns it
/// upright by its EXIF orientation (a phone's JPEG stores its pixels as the sensor read them).
pub fn decode_rgb(bytes: &[u8], max_pixels: u64) -> Result<RgbFrame, InputError> {
    // Stripped once here: the header pass then finds nothing left to copy.
    let bytes = &*without_compressed_metadata(bytes);
    let Header { width, height, .. } = header(bytes, max_pixels)?;
    let mut reader = ImageReader::new(Cursor::new(bytes)).with_guessed_format().map_err(|e| InputError::InvalidImage(e.to_string()))?;
    reader.limits(pixel_limits(width, height));
    let mut decoder = reader.into_decoder().map_err(|e| InputError::InvalidImage(e.to_string()))?;
    // An unreadable orientation tag is no reason to refuse the pixels: they are taken as stored.
    let orientation = image::ImageDecoder::orientation(&mut decoder).unwrap_or(Orientation::NoTransforms);
    if reader_is_jpeg(bytes) && !jpeg_is_whole(bytes) {
        return Err(InputError::InvalidImage(format!(
            "the JPEG ends before its end-of-image marker ({} bytes arrived): it was cut short, in the upload or on the link; send the whole file",
            bytes.len()
        )));
    }
    let mut img = DynamicImage::from_decoder(decoder).map_err(|e| InputError::InvalidImage(e.to_string()))?;
    img.apply_orientation(orientation);
    if img.width() == 0 || img.height() == 0 {
        return Err(InputError::InvalidImage("the image has no pixels".into()));
    }
    if matches!(img.color(), image::ColorType::L16 | image::ColorType::La16) {
        return Err(InputError::InvalidImage("it is a 16-bit single-channel image, as depth frames are: send the colour frame as `image` and this one as `depth`".into()));
    }
    let transparent = has_transparent_pixels(&img);
    let rgb = img.into_rgb8();
    Ok(RgbFrame { width: rgb.width(), height: rgb.height(), pixels: rgb.into_raw(), orientation: orientation.to_exif(), transparent })
}

/// Whether any pixel of the image is less than opaque.
fn has_transparent_pixels(img: &DynamicImage) -> bool {
    match img {
        DynamicImage::ImageRgba8(i) => i.pixels().any(|p| p[3] < u8::MAX),
        DynamicImage::ImageLumaA8(i) => i.pixels().any(|p| p[1] < u8::MAX),
        DynamicImage::ImageRgba16(i) => i.pixels().any(|p| p[3] < u16::MAX),
        DynamicImage::ImageLumaA16(i) => i.pixels().any(|p| p[1] < u16::MAX),
        DynamicImage::ImageRgba32F(i) => i.pixels().any(|p| p[3] < 1.0),
        _ => false,
    }
}

/// The warning for a frame whose transparent pixels were taken at their stored colour.
pub fn transparency_warning(frame: &RgbFrame) -> Option<String> {
    frame.transparent.then(|| {
        "the image has transparent pixels: its alpha channel is dropped and those pixels read at their stored colour (often black); flatten the image onto its background before sending".to_string()
    })
}

/// Whether the bytes open as a JPEG does (the format the header pass sniffed).
fn reader_is_jpeg(bytes: &[u8]) -> bool {
    bytes.starts_with(&[0xFF, 0xD8, 0xFF])
}

/// Limits of the pass that only reads an image's header (its dimensions): a little memory, so that
/// metadata bombs (a PNG's iCCP or zTXt chunk inflating to gigabytes) are refused, not inflated.
pub(crate) fn header_limits() -> image::Limits {
    let mut limits = image::Limits::default();
    limits.max_alloc = Some(16 << 20);
    limits
}

/// Limits of the pass that decodes `width`×`height` pixels: those dimensions exactly, and memory
/// for the widest pixel format (16-bit RGBA, 8 bytes) plus a little.
pub(crate) fn pixel_limits(width: u32, height: u32) -> image::Limits {
    let mut limits = image::Limits::default();
    limits.max_image_width = Some(width);
    limits.max_image_height = Some(height);
    limits.max_alloc = Some(width as u64 * height as u64 * 8 + (16 << 20));
    limits
}

/// A warning for an image the model will read but probably should not: a single-channel (grey)
/// image, which is what masks and some depth exports look like. None for colour images.
pub fn colour_warning(bytes: &[u8]) -> Option<String> {
    let bytes = &*without_compressed_metadata(bytes);
    let mut reader = ImageReader::new(Cursor::new(bytes)).with_guessed_format().ok()?;
    reader.limits(header_limits());
    let colour = image::ImageDecoder::color_type(&reader.into_decoder().ok()?);
    matches!(colour, image::ColorType::L8 | image::ColorType::La8)
        .then(|| "the image has one channel (grey): the model was trained on colour frames; if this is a mask or a depth map, send the colour frame as `image`".to_string())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn png(w: u32, h: u32) -> Vec<u8> {
        let mut out = Vec::new();
        image::RgbImage::from_pixel(w, h, image::Rgb([10, 20, 30])).write_to(&mut Cursor::new(&mut out), ImageFormat::Png).unwrap();
        out
    }

    #[test]
    fn decodes_png_and_refuses_bad_input_by_kind() {
        let ok = decode_rgb(&png(4, 3), 100).unwrap();
        assert_eq!((ok.width, ok.height, &ok.pixels[..3]), (4, 3, &[10u8, 20, 30][..]));
        assert!(matches!(decode_rgb(&[], 100), Err(InputError::EmptyImage)));
        assert!(matches!(decode_rgb(b"hello, I am text", 100), Err(InputError::InvalidImage(_))));
        let full = png(64, 64);
        assert!(matches!(decode_rgb(&full[..full.len() / 2], 1 << 20), Err(InputError::InvalidImage(_))));
        assert!(matches!(decode_rgb(&png(20, 20), 100), Err(InputError::ImageTooLarge { pixels: 400, .. })));
    }

    /// A 4×4 RGB PNG whose iCCP chunk inflates to `icc` bytes of zeros (a few kB on the wire).
    fn png_with_icc(icc: usize) -> Vec<u8> {
        let mut info = png::Info::with_size(4, 4);
        info.color_type = png::ColorType::Rgb;
        info.bit_depth = png::BitDepth::Eight;
        info.icc_profile = Some(std::borrow::Cow::Owned(vec![0u8; icc]));
        let mut out = Vec::new();
        let mut w = png::Encoder::with_info(&mut out, info).unwrap().write_header().unwrap();
        w.write_image_data(&[7u8; 4 * 4 * 3]).unwrap();
        w.finish().unwrap();
        out
    }

    /// The ICC profile as a reader under `limits` inflates it (None: not kept).
    fn profile_under(bytes: &[u8], limits: image::Limits) -> Option<usize> {
        let mut reader = ImageReader::new(Cursor::new(bytes)).with_guessed_format().unwrap();
        reader.limits(limits);
        let mut decoder = reader.into_decoder().unwrap();
        image::ImageDecoder::icc_profile(&mut decoder).ok().flatten().map(|p| p.len())
    }

    #[test]
    fn a_metadata_bomb_is_not_inflated_past_the_header_limit_and_its_pixels_still_decode() {
        let bomb = png_with_icc(64 << 20);
        assert!(bomb.len() < 200_000, "the bomb is small on the wire ({} bytes)", bomb.len());
        // Without a limit the decoder inflates all 64 MiB; under ours it stops and drops the profile.
        let mut unlimited = image::Limits::default();
        unlimited.max_alloc = None;
        assert_eq!(profile_under(&bomb, unlimited), Some(64 << 20));
        assert_eq!(profile_under(&bomb, header_limits()), None);
        assert_eq!(profile_under(&png_with_icc(3000), header_limits()), Some(3000), "a real-sized profile is kept");
        let frame = decode_rgb(&bomb, 1 << 20).unwrap();
        assert_eq!((frame.width, frame.height, frame.pixels[0]), (4, 4, 7));
    }

    #[test]
    fn compressed_metadata_chunks_are_dropped_before_any_decoder_sees_them_and_nothing_else_is() {
        let bomb = png_with_icc(64 << 20);
        let stripped = without_compressed_metadata(&bomb);
        assert!(matches!(stripped, Cow::Owned(_)) && stripped.len() < bomb.len());
        let mut unlimited = image::Limits::default();
        unlimited.max_alloc = None;
        assert_eq!(profile_under(&stripped, unlimited), None, "no profile left to inflate, under any limit");
        let frame = decode_rgb(&stripped, 1 << 20).unwrap();
        assert_eq!((frame.width, frame.height, frame.pixels[0]), (4, 4, 7));
        // A bomb cut inside its profile loses the partial chunk; a PNG without such chunks and a
        // JPEG pass through untouched.
        let plain = png(8, 8);
        assert!(matches!(without_compressed_metadata(&plain), Cow::Borrowed(b) if b == &plain[..]));
        assert!(matches!(without_compressed_metadata(&bomb[..bomb.len() / 2]), Cow::Owned(b) if b.len() < 100));
        let jpeg = b"\xff\xd8\xff\xe0 a JPEG";
        assert!(matches!(without_compressed_metadata(jpeg), Cow::Borrowed(_)));
    }

    fn jpeg(w: u32, h: u32) -> Vec<u8> {
        let mut out = Vec::new();
        let img = image::RgbImage::from_fn(w, h, |x, y| image::Rgb([(x * 7) as u8, (y * 5) as u8, ((x * y) % 251) as u8]));
        img.write_to(&mut Cursor::new(&mut out), ImageFormat::Jpeg).unwrap();
        out
    }

    #[test]
    fn a_jpeg_cut_short_is_refused_naming_it_and_a_whole_one_with_a_trailer_is_taken() {
        let whole = jpeg(64, 48);
        assert!(jpeg_is_whole(&whole));
        assert!(decode_rgb(&whole, 1 << 20).is_ok());
        for cut in [whole.len() / 2, whole.len() - 2, whole.len() - 1] {
            assert!(!jpeg_is_whole(&whole[..cut]), "cut at {cut} of {}", whole.len());
            assert!(matches!(decode_rgb(&whole[..cut], 1 << 20), Err(InputError::InvalidImage(m)) if m.contains("cut short")), "cut at {cut}");
        }
        let mut trailer = whole.clone();
        trailer.extend_from_slice(b"\0\0camera trailer");
        assert!(decode_rgb(&trailer, 1 << 20).is_ok());
        // A thumbnail's own end marker inside an APP1 segment does not make a cut file whole.
        let mut with_thumb = whole[..2].to_vec();
        let thumb = jpeg(8, 8);
        with_thumb.extend_from_slice(&[0xFF, 0xE1]);
        with_thumb.extend_from_slice(&((thumb.len() + 2) as u16).to_be_bytes());
        with_thumb.extend_from_slice(&thumb);
        with_thumb.extend_from_slice(&whole[2..]);
        assert!(jpeg_is_whole(&with_thumb));
        assert!(!jpeg_is_whole(&with_thumb[..with_thumb.len() - 100]));
    }

    #[test]
    fn a_depth_frame_sent_as_the_image_is_refused_and_a_grey_one_is_flagged() {
        let mut depth = Vec::new();
        image::ImageBuffer::<image::Luma<u16>, _>::from_pixel(4, 4, image::Luma([1000])).write_to(&mut Cursor::new(&mut depth), ImageFormat::Png).unwrap();
        assert!(matches!(decode_rgb(&depth, 100), Err(InputError::InvalidImage(m)) if m.contains("as `depth`")));
        let mut grey = Vec::new();
        image::GrayImage::from_pixel(4, 4, image::Luma([200])).write_to(&mut Cursor::new(&mut grey), ImageFormat::Png).unwrap();
        assert!(decode_rgb(&grey, 100).is_ok());
        assert!(colour_warning(&grey).is_some_and(|w| w.contains("one channel")));
        assert!(colour_warning(&png(4, 4)).is_none());
    }

    #[test]
    fn transparent_pixels_are_flagged_and_an_opaque_alpha_channel_is_not() {
        let rgba = |alpha: u8| {
            let mut out = Vec::new();
            let mut img = image::RgbaImage::from_pixel(4, 4, image::Rgba([9, 9, 9, 255]));
            img.put_pixel(2, 1, image::Rgba([9, 9, 9, alpha]));
            img.write_to(&mut Cursor::new(&mut out), ImageFormat::Png).unwrap();
            decode_rgb(&out, 100).unwrap()
        };
        assert!(transparency_warning(&rgba(0)).is_some_and(|w| w.contains("transparent")));
        assert!(transparency_warning(&rgba(255)).is_none());
        assert!(transparency_warning(&decode_rgb(&png(4, 4), 100).unwrap()).is_none());
    }
}
