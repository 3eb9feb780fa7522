//! A referring phrase read into its parts for the composed route: the head noun, the colours
//! said of it, where it is among others of its kind ("on the left", "the topmost"), a landmark it
//! is placed by ("left of the bowl"), and whether it means every object of its kind ("the balls").
//! Pure text: what the words name in an image is `compose`'s business.

use super::words::tokenize;

/// A colour word, as people name colours.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum Colour {
    /// red
    Red,
    /// orange
    Orange,
    /// yellow, gold
    Yellow,
    /// green
    Green,
    /// blue
    Blue,
    /// purple, violet
    Purple,
    /// pink
    Pink,
    /// brown, beige, tan
    Brown,
    /// black
    Black,
    /// white
    White,
    /// gray, grey, silver
    Gray,
}

impl Colour {
    /// The colour a word names, if any.
    pub fn from_word(w: &str) -> Option<Self> {
        Some(match w {
            "red" => Self::Red,
            "orange" => Self::Orange,
            "yellow" | "gold" | "golden" => Self::Yellow,
            "green" => Self::Green,
            "blue" => Self::Blue,
            "purple" | "violet" => Self::Purple,
            "pink" => Self::Pink,
            "brown" | "beige" | "tan" => Self::Brown,
            "black" => Self::Black,
            "white" => Self::White,
            "gray" | "grey" | "silver" => Self::Gray,
            _ => return None,
        })
    }
}

/// Where an object is among the candidates of its kind.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Place {
    /// The smallest x.
    Left,
    /// The largest x.
    Right,
    /// The smallest y.
    Top,
    /// The largest y.
    Bottom,
    /// The nearest the image's centre.
    Middle,
    /// The largest box.
    Largest,
    /// The smallest box.
    Smallest,
    /// The nearest the camera (the lowest median depth; with no depth, the lowest box bottom).
    Nearest,
    /// The farthest from the camera.
    Farthest,
}

/// How the object stands to a landmark.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Relation {
    /// left of
    LeftOf,
    /// right of
    RightOf,
    /// on, above, over, on top of
    Above,
    /// under, below, beneath
    Below,
    /// next to, beside, near, by
    NextTo,
    /// in front of
    InFrontOf,
    /// behind
    Behind,
}

/// A phrase read into its parts.
#[derive(Clone, Debug, PartialEq)]
pub struct Phrase {
    /// The noun phrase's words, the last singular ("coffee mug", "bald man"); empty when the
    /// phrase names no kind ("the one on the left").
    pub noun: Vec<String>,
    /// The noun's last word as said ("cookies" when `noun` ends in the rules' "cooky").
    pub said: String,
    /// The colours said of the object (also those of what it wears: "the man in the white coat").
    pub colours: Vec<Colour>,
    /// Where it is among its kind, and which of them counting from there (0: the most).
    pub place: Option<(Place, usize)>,
    /// Every object of the kind is meant ("the balls", "all cups").
    pub plural: bool,
    /// A landmark it is placed by, and how.
    pub landmark: Option<(Relation, Box<Phrase>)>,
}

/// Words that carry nothing for finding the object.
const FILLERS: &[&str] = &[
    "the", "a", "an", "this", "that", "please", "find", "show", "me", "point", "get", "grab", "pick", "give", "where", "is", "are", "one", "object", "thing", "which", "its", "side", "corner", "part",
    "most", "very",
];
/// Words that make the phrase mean every object of its kind.
const EVERY: &[&str] = &["all", "every", "each", "both", "these", "those"];
/// Nouns whose plural form names one object.
const PLURALIA: &[&str] =
    &["scissors", "eyeglasses", "spectacles", "sunglasses", "pants", "trousers", "jeans", "shorts", "binoculars", "headphones", "tongs", "pliers", "tweezers", "goggles", "clothes"];

/// A place word and the rank it implies ("second" is rank 1 from the left).
fn place_word(w: &str) -> Option<(Place, usize)> {
    Some(match w {
        "left" | "leftmost" => (Place::Left, 0),
        "right" | "rightmost" => (Place::Right, 0),
        "top" | "topmost" | "upper" | "uppermost" | "highest" => (Place::Top, 0),
        "bottom" | "bottommost" | "lower" | "lowest" | "lowermost" => (Place::Bottom, 0),
        "middle" | "center" | "centre" | "central" | "centermost" | "centremost" => (Place::Middle, 0),
        "big" | "bigger" | "biggest" | "large" | "larger" | "largest" | "huge" | "tall" | "taller" | "tallest" => (Place::Largest, 0),
        "small" | "smaller" | "smallest" | "little" | "tiny" | "short" | "shorter" | "shortest" => (Place::Smallest, 0),
        "nearest" | "closest" | "near" | "front" => (Place::Nearest, 0),
        "farthest" | "furthest" | "far" | "back" => (Place::Farthest, 0),
        "first" => (Place::Left, 0),
        "second" => (Place::Left, 1),
        "third" => (Place::Left, 2),
        "last" => (Place::Right, 0),
        _ => return None,
    })
}

/// The singular of an English noun ("boxes" → "box", "candies" → "candy", "men" → "man"), or the
/// word itself when it is not a plural.
pub fn singular(w: &str) -> String {
    const IRREGULAR: &[(&str, &str)] = &[
        ("people", "person"),
        ("men", "man"),
        ("women", "woman"),
        ("children", "child"),
        ("mice", "mouse"),
        ("feet", "foot"),
        ("teeth", "tooth"),
        ("geese", "goose"),
        ("knives", "knife"),
        ("leaves", "leaf"),
        ("shelves", "shelf"),
        ("loaves", "loaf"),
        ("wolves", "wolf"),
        ("halves", "half"),
    ];
    if let Some((_, s)) = IRREGULAR.iter().find(|(p, _)| *p == w) {
        return s.to_string();
    }
    if PLURALIA.contains(&w) || w.len() < 4 || w.ends_with("ss") || w.ends_with("us") || w.ends_with("is") {
        return w.to_string();
    }
    if let Some(stem) = w.strip_suffix("ies") {
        return format!("{stem}y");
    }
    for end in ["ses", "xes", "zes", "ches", "shes", "oes"] {
        if let Some(stem) = w.strip_suffix(end) {
            return format!("{stem}{}", &end[..end.len() - 2]);
        }
    }
    w.strip_suffix('s').map_or_else(|| w.to_string(), str::to_string)
}

/// The relation a run of words starting at `i` names, and how many words it takes.
fn relation_at(t: &[&str], i: usize) -> Option<(Relation, usize)> {
    let at = |k: usize| t.get(i + k).copied().unwrap_or("");
    let side = |w: &str| match w {
        "left" => Some(Relation::LeftOf),
        "right" => Some(Relation::RightOf),
        _ => None,
    };
    // "left of", "to the left of", "on the right of" (articles are gone by now).
    if let (Some(r), "of") = (side(at(0)), at(1)) {
        return Some((r, 2));
    }
    if let ("to" | "on" | "at", Some(r), "of") = (at(0), side(at(1)), at(2)) {
        return Some((r, 3));
    }
    Some(match (at(0), at(1), at(2)) {
        ("in", "front", "of") => (Relation::InFrontOf, 3),
        ("on", "top", "of") => (Relation::Above, 3),
        ("next", "to", _) => (Relation::NextTo, 2),
        ("close", "to", _) => (Relation::NextTo, 2),
        ("behind", ..) => (Relation::Behind, 1),
        ("beside" | "near" | "by" | "besides" | "alongside", ..) => (Relation::NextTo, 1),
        ("on" | "above" | "over" | "atop" | "onto", ..) => (Relation::Above, 1),
        ("under" | "below" | "beneath" | "underneath", ..) => (Relation::Below, 1),
        _ => return None,
    })
}

/// Reads a phrase.
pub fn parse(text: &str) -> Phrase {
    let tokens = tokenize(text);
    let words: Vec<&str> = tokens.iter().map(String::as_str).filter(|w| !FILLERS.contains(w)).collect();
    parse_words(&words)
}

fn parse_words(t: &[&str]) -> Phrase {
    let mut phrase = Phrase { noun: Vec::new(), said: String::new(), colours: Vec::new(), place: None, plural: false, landmark: None };
    let mut rest: Vec<&str> = Vec::new();
    let mut i = 0;
    while i < t.len() {
        let w = t[i];
        // A place said after the noun: "on the left", "at the top", "in the middle" (not "... of").
        if matches!(w, "on" | "at" | "in" | "to") && t.get(i + 1).and_then(|n| place_word(n)).is_some() && t.get(i + 2) != Some(&"of") {
            phrase.place = place_word(t[i + 1]);
            i += 2;
            continue;
        }
        if let Some((rel, len)) = relation_at(t, i).filter(|_| !rest.is_empty()) {
            let landmark = parse_words(&t[i + len..]);
            if !landmark.noun.is_empty() {
                phrase.landmark = Some((rel, Box::new(landmark)));
            }
            break;
        }
        // What it wears or holds: its colours are the object's, the rest is not a landmark.
        if matches!(w, "in" | "with" | "wearing" | "holding" | "having") && !rest.is_empty() {
            phrase.colours.extend(t[i + 1..].iter().filter_map(|w| Colour::from_word(w)));
            break;
        }
        if EVERY.contains(&w) {
            phrase.plural = true;
        } else if let Some(p) = place_word(w) {
            // "second" then "left"/"right": the rank stays, the side is the later word's.
            phrase.place = Some(match phrase.place {
                Some((_, rank)) if rank > 0 => (p.0, rank),
                _ => p,
            });
        } else if !matches!(w, "of" | "and" | "to" | "on" | "at" | "in" | "from") {
            rest.push(w);
        }
        i += 1;
    }
    // Colours before the noun; a colour word last names the thing itself ("the orange").
    let mut noun: Vec<&str> = Vec::new();
    for (k, w) in rest.iter().enumerate() {
        match Colour::from_word(w) {
            Some(c) if k + 1 < rest.len() => phrase.colours.push(c),
            _ => noun.push(w),
        }
    }
    if let Some(last) = noun.last_mut() {
        let s = singular(last);
        if s != *last {
            phrase.plural = true;
        }
        phrase.said = last.to_string();
        phrase.noun = noun[..noun.len() - 1].iter().map(|w| w.to_string()).chain([s]).collect();
    }
    phrase
}

#[cfg(test)]
mod tests {
    use super::*;

    fn noun(p: &Phrase) -> String {
        p.noun.join(" ")
    }

    #[test]
    fn the_head_noun_keeps_its_compound_and_loses_its_article() {
        let p = parse("the coffee mug");
        assert_eq!(noun(&p), "coffee mug");
        assert!(!p.plural && p.colours.is_empty() && p.place.is_none() && p.landmark.is_none());
        assert_eq!(noun(&parse("Please find the flower pot.")), "flower pot");
    }

    #[test]
    fn colours_before_the_noun_are_attributes_and_a_last_colour_word_is_the_noun() {
        let p = parse("the red apple");
        assert_eq!((noun(&p), p.colours.clone()), ("apple".into(), vec![Colour::Red]));
        let p = parse("the orange");
        assert_eq!((noun(&p), p.colours.len()), ("orange".into(), 0));
        let p = parse("the orange balls");
        assert_eq!((noun(&p), p.colours.clone(), p.plural), ("ball".into(), vec![Colour::Orange], true));
        assert_eq!(parse("the grey cat").colours, vec![Colour::Gray]);
    }

    #[test]
    fn places_are_read_before_or_after_the_noun() {
        assert_eq!(parse("the man on the left").place, Some((Place::Left, 0)));
        assert_eq!(noun(&parse("the man on the left")), "man");
        assert_eq!(parse("the leftmost red ball").place, Some((Place::Left, 0)));
        assert_eq!(parse("the topmost blue ball").place, Some((Place::Top, 0)));
        assert_eq!(parse("the building in the middle").place, Some((Place::Middle, 0)));
        assert_eq!(parse("the second cup from the right").place, Some((Place::Right, 1)));
        assert_eq!(parse("the dog at the top").place, Some((Place::Top, 0)));
        assert_eq!(parse("the biggest box").place, Some((Place::Largest, 0)));
    }

    #[test]
    fn a_relation_splits_the_phrase_into_the_object_and_its_landmark() {
        let p = parse("the cup left of the bowl");
        let (rel, lm) = p.landmark.clone().unwrap();
        assert_eq!((noun(&p), rel, noun(&lm)), ("cup".into(), Relation::LeftOf, "bowl".into()));
        let p = parse("the red mug to the right of the blue plate");
        let (rel, lm) = p.landmark.clone().unwrap();
        assert_eq!((noun(&p), p.colours.clone(), rel, noun(&lm), lm.colours.clone()), ("mug".into(), vec![Colour::Red], Relation::RightOf, "plate".into(), vec![Colour::Blue]));
        assert_eq!(parse("the book on the table").landmark.unwrap().0, Relation::Above);
        assert_eq!(parse("the ball next to the box").landmark.unwrap().0, Relation::NextTo);
        assert_eq!(parse("the can in front of the bottle").landmark.unwrap().0, Relation::InFrontOf);
        assert_eq!(parse("the box under the chair").landmark.unwrap().0, Relation::Below);
    }

    #[test]
    fn what_an_object_wears_gives_its_colour_not_a_landmark() {
        let p = parse("the woman in the orange suit");
        assert_eq!((noun(&p), p.colours.clone(), p.landmark.is_none()), ("woman".into(), vec![Colour::Orange], true));
        assert_eq!(noun(&parse("the man in the white coat")), "man");
    }

    #[test]
    fn plurals_mean_every_object_of_the_kind() {
        for (text, want) in [("the blue balls", "ball"), ("the boxes", "box"), ("the green candies", "candy"), ("the coins", "coin"), ("all cups", "cup"), ("the people", "person")] {
            let p = parse(text);
            assert!(p.plural, "{text}");
            assert_eq!(noun(&p), want, "{text}");
        }
        for text in ["the scissors", "the glass", "the bus", "the eyeglasses", "the cup"] {
            assert!(!parse(text).plural, "{text}");
        }
    }

    #[test]
    fn a_phrase_without_a_kind_has_no_noun() {
        assert!(parse("the one on the left").noun.is_empty());
        assert!(parse("!!!").noun.is_empty());
    }
}
