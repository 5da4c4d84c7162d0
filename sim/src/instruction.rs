//! What an instruction asks for: which basket (by colour or by side), read from its words.

use crate::episode::{BasketColour, EpisodeSpec, Side};

/// The basket an instruction names.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize)]
pub enum BasketTarget {
    Colour(BasketColour),
    Side(Side),
}

impl BasketTarget {
    /// The colour of the basket meant in `episode`.
    pub fn colour(self, episode: &EpisodeSpec) -> BasketColour {
        match self {
            BasketTarget::Colour(c) => c,
            BasketTarget::Side(s) => episode.colour_on(s),
        }
    }
}

/// The basket named in `text` ("... in the red basket", "... into the left basket"), or `None`
/// when it names none. A colour wins over a side when both appear ("the red basket on the
/// left"). "left"/"right" followed by "hand" choose a hand, not a basket.
pub fn basket_target(text: &str) -> Option<BasketTarget> {
    let words: Vec<String> = text
        .split(|c: char| !c.is_alphanumeric())
        .filter(|w| !w.is_empty())
        .map(|w| w.to_lowercase())
        .collect();
    if words.iter().any(|w| w == "red") {
        return Some(BasketTarget::Colour(BasketColour::Red));
    }
    if words.iter().any(|w| w == "blue") {
        return Some(BasketTarget::Colour(BasketColour::Blue));
    }
    for (i, w) in words.iter().enumerate() {
        let side = match w.as_str() {
            "left" => Side::Left,
            "right" => Side::Right,
            _ => continue,
        };
        let next = words.get(i + 1).map(String::as_str);
        if matches!(next, Some("hand") | Some("arm") | Some("gripper")) {
            continue;
        }
        return Some(BasketTarget::Side(side));
    }
    None
}

/// The hand an instruction asks to grasp with ("with the left hand"), if any.
pub fn hand_named(text: &str) -> Option<Side> {
    let lower = text.to_lowercase();
    if lower.contains("left hand") || lower.contains("left arm") {
        Some(Side::Left)
    } else if lower.contains("right hand") || lower.contains("right arm") {
        Some(Side::Right)
    } else {
        None
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn colours_sides_and_hands() {
        use BasketTarget::*;
        assert_eq!(
            basket_target("search for the bottle and put it in the red basket"),
            Some(Colour(BasketColour::Red))
        );
        assert_eq!(
            basket_target("Put the bottle in the BLUE basket."),
            Some(Colour(BasketColour::Blue))
        );
        assert_eq!(
            basket_target("place it into the left basket"),
            Some(Side(crate::episode::Side::Left))
        );
        assert_eq!(
            basket_target("grasp the bottle with the right hand and put it in the left basket"),
            Some(Side(crate::episode::Side::Left))
        );
        assert_eq!(basket_target("grasp the bottle with the right hand"), None);
        assert_eq!(basket_target("look around for the bottle"), None);
        assert_eq!(
            hand_named("grasp the bottle with the right hand"),
            Some(crate::episode::Side::Right)
        );
    }
}
