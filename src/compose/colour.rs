//! Colour words measured on pixels: each pixel is given the colour name a person would use
//! (by hue, saturation and value), and an object's colour is the share of its pixels so named.
//! The object's pixels are the central part of its box, where the object is and its background
//! mostly is not.

use crate::preprocess::phrase::Colour;

/// The colour name of one RGB8 pixel.
pub fn name(r: u8, g: u8, b: u8) -> Colour {
    let (r, g, b) = (r as f32 / 255.0, g as f32 / 255.0, b as f32 / 255.0);
    let max = r.max(g).max(b);
    let min = r.min(g).min(b);
    let v = max;
    let s = if max > 0.0 { (max - min) / max } else { 0.0 };
    if v < 0.2 {
        return Colour::Black;
    }
    if s < 0.2 {
        return if v > 0.72 {
            Colour::White
        } else if v < 0.3 {
            Colour::Black
        } else {
            Colour::Gray
        };
    }
    let d = max - min;
    let h = if max == r {
        60.0 * ((g - b) / d).rem_euclid(6.0)
    } else if max == g {
        60.0 * ((b - r) / d + 2.0)
    } else {
        60.0 * ((r - g) / d + 4.0)
    };
    match h {
        h if !(12.0..340.0).contains(&h) => {
            if s < 0.5 && v > 0.75 {
                Colour::Pink
            } else if v < 0.45 {
                Colour::Brown
            } else {
                Colour::Red
            }
        }
        h if h < 42.0 => {
            if v < 0.6 {
                Colour::Brown
            } else {
                Colour::Orange
            }
        }
        h if h < 70.0 => {
            if v < 0.45 {
                Colour::Brown
            } else {
                Colour::Yellow
            }
        }
        h if h < 165.0 => Colour::Green,
        h if h < 255.0 => Colour::Blue,
        h if h < 290.0 => Colour::Purple,
        _ => Colour::Pink,
    }
}

/// The share of the pixels in the central half (each way) of `xyxy` (pixels of a `width`×`height`
/// RGB8 frame) named `colour`, read on a grid of at most 32×32 samples; 0 for an empty box.
pub fn share(rgb: &[u8], width: u32, height: u32, xyxy: [f32; 4], colour: Colour) -> f32 {
    let (w, h) = (width as f32, height as f32);
    let (cx, cy) = ((xyxy[0] + xyxy[2]) / 2.0, (xyxy[1] + xyxy[3]) / 2.0);
    let (hw, hh) = ((xyxy[2] - xyxy[0]) / 4.0, (xyxy[3] - xyxy[1]) / 4.0);
    let (x0, x1) = ((cx - hw).clamp(0.0, w - 1.0), (cx + hw).clamp(0.0, w - 1.0));
    let (y0, y1) = ((cy - hh).clamp(0.0, h - 1.0), (cy + hh).clamp(0.0, h - 1.0));
    let (mut hits, mut all) = (0u32, 0u32);
    for j in 0..32 {
        for i in 0..32 {
            let x = (x0 + (x1 - x0) * (i as f32 + 0.5) / 32.0) as usize;
            let y = (y0 + (y1 - y0) * (j as f32 + 0.5) / 32.0) as usize;
            let p = 3 * (y * width as usize + x);
            let Some(px) = rgb.get(p..p + 3) else { continue };
            all += 1;
            hits += (name(px[0], px[1], px[2]) == colour) as u32;
        }
    }
    if all == 0 {
        0.0
    } else {
        hits as f32 / all as f32
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn plain_colours_get_the_names_people_give_them() {
        for (rgb, want) in [
            ([220, 30, 30], Colour::Red),
            ([250, 130, 20], Colour::Orange),
            ([240, 220, 40], Colour::Yellow),
            ([40, 160, 50], Colour::Green),
            ([30, 60, 220], Colour::Blue),
            ([120, 40, 170], Colour::Purple),
            ([250, 130, 180], Colour::Pink),
            ([115, 70, 30], Colour::Brown),
            ([15, 15, 18], Colour::Black),
            ([240, 240, 235], Colour::White),
            ([128, 128, 132], Colour::Gray),
        ] {
            assert_eq!(name(rgb[0], rgb[1], rgb[2]), want, "{rgb:?}");
        }
    }

    #[test]
    fn the_share_is_read_on_the_boxs_centre_not_its_border() {
        // A 40×40 frame: blue everywhere, a red square in the middle 20×20.
        let mut rgb = vec![0u8; 40 * 40 * 3];
        for y in 0..40 {
            for x in 0..40 {
                let red = (10..30).contains(&x) && (10..30).contains(&y);
                rgb[3 * (y * 40 + x)..][..3].copy_from_slice(if red { &[220, 30, 30] } else { &[30, 60, 220] });
            }
        }
        let whole = [0.0, 0.0, 40.0, 40.0];
        assert!(share(&rgb, 40, 40, whole, Colour::Red) > 0.95);
        assert!(share(&rgb, 40, 40, whole, Colour::Blue) < 0.05);
        assert!(share(&rgb, 40, 40, [0.0, 0.0, 10.0, 10.0], Colour::Blue) > 0.95);
        assert_eq!(share(&rgb, 40, 40, [50.0, 50.0, 50.0, 50.0], Colour::Red), 0.0);
    }
}
