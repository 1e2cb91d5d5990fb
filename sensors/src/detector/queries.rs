//! What an open-vocabulary detector "understands" by a text query: the object classes it fires
//! on, how strongly, and which static things and posters fool it.
//!
//! The paper's operators asked generic questions ("small items", "electronics", "trash",
//! "clothing", "dishes", "general clutter", §5.1) and the detector answered with real objects
//! *and* with look-alikes: a keyboard printed on a poster flagged as electronics (Figure 4),
//! monitors and bins that never change, 40 poster clusters for "general clutter" in the
//! presentation space and none on real objects anywhere (Table 1). A [`QueryProfile`] encodes
//! that behaviour per query so the simulated detector reproduces it. Texts that are not one of
//! the paper's queries fall back to class names and a few synonyms ("mug", "backpacks",
//! "wiring", "outerwear"); anything else matches nothing, as a real detector asked for an
//! object that is not there returns only noise.

use crate::classes::ObjectClass;

/// Every object class, in declaration order (the classes module has no list of its own).
pub const ALL_CLASSES: [ObjectClass; 39] = {
    use ObjectClass::*;
    [
        Wall, Floor, Ceiling, Door, Window, Desk, Table, Shelf, Sofa, Chair, Cabinet, Lamp, Plant, Monitor,
        Bin, Clothing, Jacket, Hat, Glove, Blanket, Dish, Mug, Toy, Cable, Book, Paper, Notepad, Phone,
        Charger, Laptop, Keyboard, Bag, Backpack, SodaBottle, Bottle, LunchBox, Trash, Person, Poster,
    ]
};

/// The recall group of a class: detectors find big things more reliably than small ones,
/// so the simulated recall is configured per group (see `DetectorConfig::recall`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum RecallCategory {
    /// Hand-sized things: phones, chargers, cables, mugs, papers, gloves, bottles, ...
    SmallThing,
    /// Bigger movable things: laptops, bags, jackets, blankets, keyboards, clothing.
    LargeThing,
    /// Furniture and static scenery (desks, shelves, monitors, bins, plants).
    Furniture,
    /// Walls, floor, ceiling, doors, windows.
    Structure,
    /// People.
    Person,
    /// Posters (pictures of things).
    Poster,
}

/// The recall group of `class`. Exhaustive on purpose: a new class must be placed here.
pub fn recall_category(class: ObjectClass) -> RecallCategory {
    use ObjectClass::*;
    match class {
        Wall | Floor | Ceiling | Door | Window => RecallCategory::Structure,
        Desk | Table | Shelf | Sofa | Chair | Cabinet | Lamp | Plant | Monitor | Bin => {
            RecallCategory::Furniture
        }
        Hat | Glove | Dish | Mug | Toy | Cable | Book | Paper | Notepad | Phone | Charger | SodaBottle
        | Bottle | LunchBox | Trash => RecallCategory::SmallThing,
        Clothing | Jacket | Blanket | Laptop | Keyboard | Bag | Backpack => RecallCategory::LargeThing,
        Person => RecallCategory::Person,
        Poster => RecallCategory::Poster,
    }
}

/// The paper's generic queries (§5.1, Table 1).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum PaperQuery {
    /// "small items"
    SmallItems,
    /// "electronics"
    Electronics,
    /// "trash"
    Trash,
    /// "clothing"
    Clothing,
    /// "dishes"
    Dishes,
    /// "general clutter"
    GeneralClutter,
}

impl PaperQuery {
    /// All of them, in the paper's order of Table 1 rows (alphabetical there).
    pub const ALL: [PaperQuery; 6] = [
        PaperQuery::SmallItems,
        PaperQuery::Electronics,
        PaperQuery::Trash,
        PaperQuery::Clothing,
        PaperQuery::Dishes,
        PaperQuery::GeneralClutter,
    ];

    /// The canonical query text.
    pub fn text(self) -> &'static str {
        match self {
            PaperQuery::SmallItems => "small items",
            PaperQuery::Electronics => "electronics",
            PaperQuery::Trash => "trash",
            PaperQuery::Clothing => "clothing",
            PaperQuery::Dishes => "dishes",
            PaperQuery::GeneralClutter => "general clutter",
        }
    }

    /// Recognises the canonical text and a few paraphrases (after [`normalize`]).
    pub fn parse(normalized: &str) -> Option<PaperQuery> {
        Some(match normalized {
            "small items" | "small item" | "small objects" | "small object" | "small things" => {
                PaperQuery::SmallItems
            }
            "electronics" | "electronic" | "electronic devices" | "electronic device" | "devices" => {
                PaperQuery::Electronics
            }
            "trash" | "garbage" | "litter" | "rubbish" | "waste" => PaperQuery::Trash,
            "clothing" | "clothes" | "garments" | "apparel" => PaperQuery::Clothing,
            "dishes" | "dishware" | "tableware" | "crockery" => PaperQuery::Dishes,
            "general clutter" | "clutter" | "mess" => PaperQuery::GeneralClutter,
            _ => return None,
        })
    }
}

/// How a query relates to one object.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Match {
    /// The object is what the query asks for; the value is the semantic affinity in (0, 1]
    /// (1 = the prototypical answer, e.g. a phone for "electronics"; lower for borderline
    /// members such as a water bottle for "trash"). Lower affinity means lower recall and
    /// lower likelihoods.
    Target(f64),
    /// A static object that looks like an answer (a monitor for "electronics", a bin for
    /// "trash"): a false-positive target, with how strongly it fools the detector, in (0, 1].
    LookAlike(f64),
    /// A poster whose picture matches the query (or any poster for "general clutter"):
    /// a false-positive target on part of the poster, with its strength in (0, 1].
    Poster(f64),
}

/// What the detector makes of one query text.
#[derive(Debug, Clone, PartialEq)]
pub struct QueryProfile {
    /// The text as given.
    pub text: String,
    /// The paper's query this text names, if any.
    pub paper: Option<PaperQuery>,
    /// Classes that answer the query, with their affinity in (0, 1].
    pub targets: Vec<(ObjectClass, f64)>,
    /// Static classes that fool the detector for this query, with their strength in (0, 1].
    pub lookalikes: Vec<(ObjectClass, f64)>,
    /// Strength with which *every* poster fires, whatever it depicts (visual clutter).
    pub any_poster: Option<f64>,
    /// Multiplies the recall of targets: vague queries find real objects less often
    /// (the paper's "general clutter" found no real object in any environment).
    pub target_recall_scale: f64,
    /// Added to the mean likelihood of targets (negative for vague queries).
    pub target_likelihood_shift: f64,
}

impl QueryProfile {
    /// The profile of `text`: a paper query, else class names and synonyms, else nothing.
    pub fn for_text(text: &str) -> QueryProfile {
        let norm = normalize(text);
        if let Some(q) = PaperQuery::parse(&norm) {
            return QueryProfile { text: text.to_owned(), ..paper_profile(q) };
        }
        let targets = class_names(&norm);
        let lookalikes = named_lookalikes(&targets);
        QueryProfile {
            text: text.to_owned(),
            paper: None,
            targets,
            lookalikes,
            any_poster: None,
            target_recall_scale: 1.0,
            target_likelihood_shift: 0.0,
        }
    }

    /// The profile of one of the paper's queries.
    pub fn paper(q: PaperQuery) -> QueryProfile {
        paper_profile(q)
    }

    /// True when the query matches no class and no poster: its masks hold only noise.
    pub fn matches_nothing(&self) -> bool {
        self.targets.is_empty() && self.lookalikes.is_empty() && self.any_poster.is_none()
    }

    /// The affinity of `class` as a target, if it is one.
    pub fn target_affinity(&self, class: ObjectClass) -> Option<f64> {
        self.targets.iter().find(|(c, _)| *c == class).map(|(_, a)| *a)
    }

    /// How the query relates to an object of `class` (posters: showing `depicts`).
    ///
    /// A poster fools the detector when its picture shows a target or a look-alike of the
    /// query (slightly weaker than the real thing: a picture is flat and stylised), or when
    /// the query fires on every poster.
    pub fn classify(&self, class: ObjectClass, depicts: Option<ObjectClass>) -> Option<Match> {
        if class == ObjectClass::Poster {
            let pictured = depicts.and_then(|d| {
                self.target_affinity(d)
                    .or_else(|| self.lookalikes.iter().find(|(c, _)| *c == d).map(|(_, a)| *a))
            });
            let strength = match (pictured, self.any_poster) {
                (Some(p), Some(a)) => Some(p.max(a)),
                (p, a) => p.or(a),
            };
            // A query naming "poster" itself gets posters as targets, below.
            if let Some(s) = strength {
                return Some(Match::Poster(s));
            }
        }
        if let Some(a) = self.target_affinity(class) {
            return Some(Match::Target(a));
        }
        self.lookalikes.iter().find(|(c, _)| *c == class).map(|(_, a)| Match::LookAlike(*a))
    }
}

/// Lower-case, trimmed, inner whitespace collapsed, trailing punctuation dropped.
pub fn normalize(text: &str) -> String {
    let lower = text.trim().to_lowercase();
    let words: Vec<&str> =
        lower.split(|c: char| c.is_whitespace() || c == '_' || c == '-').filter(|w| !w.is_empty()).collect();
    words.join(" ").trim_end_matches(['.', '!', '?', ',', ';', ':']).to_owned()
}

/// English plural to singular for the last word, good enough for object nouns.
fn singular(word: &str) -> String {
    if let Some(stem) = word.strip_suffix("ies")
        && stem.len() > 1
    {
        return format!("{stem}y");
    }
    for suffix in ["ches", "shes", "sses", "xes"] {
        if word.ends_with(suffix) {
            return word[..word.len() - 2].to_owned();
        }
    }
    if word.len() > 3 && word.ends_with('s') && !word.ends_with("ss") {
        return word[..word.len() - 1].to_owned();
    }
    word.to_owned()
}

/// Classes named by a (normalized) text: class names, plurals and synonyms.
fn class_names(norm: &str) -> Vec<(ObjectClass, f64)> {
    use ObjectClass::*;
    let mut words: Vec<&str> = norm.split(' ').collect();
    let last = words.pop().map(singular).unwrap_or_default();
    let mut key = words.join("_");
    if !key.is_empty() {
        key.push('_');
    }
    key.push_str(&last);
    let synonyms: &[(ObjectClass, f64)] = match key.as_str() {
        "cup" | "coffee_cup" | "coffee_mug" => &[(Mug, 1.0)],
        "plate" | "bowl" => &[(Dish, 1.0)],
        "bottle" => &[(Bottle, 1.0), (SodaBottle, 0.9)],
        "water_bottle" => &[(Bottle, 1.0)],
        "soda" | "can" | "soda_can" | "drink" => &[(SodaBottle, 1.0)],
        "wire" | "wiring" | "cord" | "cabling" => &[(Cable, 1.0)],
        "cellphone" | "smartphone" | "mobile_phone" | "cell_phone" | "mobile" => &[(Phone, 1.0)],
        "power_bank" | "adapter" | "power_adapter" => &[(Charger, 1.0)],
        "computer" | "notebook_computer" => &[(Laptop, 1.0), (Keyboard, 0.6)],
        "screen" | "tv" | "television" | "display" => &[(Monitor, 1.0)],
        "handbag" | "purse" => &[(Bag, 1.0)],
        "rucksack" | "knapsack" => &[(Backpack, 1.0)],
        "coat" => &[(Jacket, 1.0)],
        "cap" | "beanie" => &[(Hat, 1.0)],
        "mitten" => &[(Glove, 1.0)],
        "throw" => &[(Blanket, 1.0)],
        "shirt" | "sweater" | "scarf" | "trouser" | "pant" | "garment" | "cloth" => &[(Clothing, 1.0)],
        "outerwear" => &[(Jacket, 1.0), (Hat, 0.9), (Glove, 0.9)],
        "document" => &[(Paper, 1.0), (Notepad, 0.6)],
        "notebook" => &[(Notepad, 1.0)],
        "lunchbox" => &[(LunchBox, 1.0)],
        "people" | "human" => &[(Person, 1.0)],
        "bag" => &[(Bag, 1.0), (Backpack, 0.7)],
        _ => &[],
    };
    if !synonyms.is_empty() {
        return synonyms.to_vec();
    }
    ALL_CLASSES.iter().filter(|c| c.name() == key).map(|c| (*c, 1.0)).collect()
}

/// Static look-alikes of a query that names classes directly.
fn named_lookalikes(targets: &[(ObjectClass, f64)]) -> Vec<(ObjectClass, f64)> {
    use ObjectClass::*;
    let mut out: Vec<(ObjectClass, f64)> = Vec::new();
    for (t, _) in targets {
        let extra: &[(ObjectClass, f64)] = match t {
            Laptop | Keyboard => &[(Monitor, 0.5)],
            Trash | SodaBottle => &[(Bin, 0.4)],
            Book => &[(Shelf, 0.3)],
            _ => &[],
        };
        for e in extra {
            if !targets.iter().any(|(c, _)| *c == e.0) && !out.iter().any(|(c, _)| *c == e.0) {
                out.push(*e);
            }
        }
    }
    out
}

/// Classes with their affinity or strength, as written in the tables below.
type Weights = &'static [(ObjectClass, f64)];

fn paper_profile(q: PaperQuery) -> QueryProfile {
    use ObjectClass::*;
    let (targets, lookalikes, any_poster, scale, shift): (Weights, Weights, _, _, _) = match q {
        // Everything hand-sized; furniture bits that are small (lamps, potted plants, bins)
        // fool it. The paper's largest unchanged counts (45 / 24 / 63 clusters).
        PaperQuery::SmallItems => (
            &[
                (Phone, 1.0),
                (Charger, 1.0),
                (Cable, 0.8),
                (Mug, 1.0),
                (Dish, 0.8),
                (Glove, 0.9),
                (Hat, 0.8),
                (Notepad, 0.9),
                (Paper, 0.8),
                (Toy, 1.0),
                (Book, 0.8),
                (SodaBottle, 1.0),
                (Bottle, 1.0),
                (Trash, 0.8),
                (LunchBox, 0.9),
                (Keyboard, 0.5),
            ],
            &[(Lamp, 0.6), (Plant, 0.5), (Bin, 0.5)],
            None,
            1.0,
            0.0,
        ),
        // Figure 4: a keyboard in a poster; monitors are electronics that never change.
        PaperQuery::Electronics => (
            &[(Phone, 1.0), (Charger, 0.9), (Laptop, 1.0), (Keyboard, 1.0), (Cable, 0.7)],
            &[(Monitor, 1.0), (Lamp, 0.3)],
            None,
            1.0,
            0.0,
        ),
        PaperQuery::Trash => {
            (&[(Trash, 1.0), (SodaBottle, 0.9), (Paper, 0.8), (Bottle, 0.6)], &[(Bin, 0.9)], None, 1.0, 0.0)
        }
        // People wear clothing: the detector fires on them (transient false positives).
        PaperQuery::Clothing => (
            &[(Clothing, 1.0), (Jacket, 1.0), (Hat, 0.9), (Glove, 0.8), (Blanket, 0.6)],
            &[(Person, 0.7), (Sofa, 0.2)],
            None,
            1.0,
            0.0,
        ),
        PaperQuery::Dishes => (&[(Dish, 1.0), (Mug, 0.9), (LunchBox, 0.4)], &[], None, 1.0, 0.0),
        // Table 1: 40 unchanged clusters in the poster-covered presentation space, none in
        // the home or office: posters and cluttered shelves fire, real objects rarely do.
        PaperQuery::GeneralClutter => (
            &[
                (Bag, 1.0),
                (Backpack, 1.0),
                (Book, 1.0),
                (Toy, 1.0),
                (Paper, 1.0),
                (Clothing, 0.9),
                (Blanket, 0.8),
                (Jacket, 0.8),
                (Cable, 0.8),
                (Notepad, 0.8),
                (Trash, 0.8),
                (Dish, 0.6),
                (Mug, 0.6),
                (Phone, 0.6),
                (Charger, 0.6),
                (Laptop, 0.6),
                (Keyboard, 0.6),
                (Hat, 0.6),
                (Glove, 0.6),
                (SodaBottle, 0.6),
                (Bottle, 0.6),
                (LunchBox, 0.6),
            ],
            &[(Shelf, 0.7), (Plant, 0.3)],
            Some(0.9),
            0.35,
            -0.2,
        ),
    };
    QueryProfile {
        text: q.text().to_owned(),
        paper: Some(q),
        targets: targets.to_vec(),
        lookalikes: lookalikes.to_vec(),
        any_poster,
        target_recall_scale: scale,
        target_likelihood_shift: shift,
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use ObjectClass::*;

    fn targets(q: &QueryProfile) -> Vec<ObjectClass> {
        q.targets.iter().map(|(c, _)| *c).collect()
    }

    #[test]
    fn all_classes_is_complete_and_unique() {
        let mut names: Vec<String> = ALL_CLASSES.iter().map(|c| c.name()).collect();
        names.sort();
        names.dedup();
        assert_eq!(names.len(), ALL_CLASSES.len());
        // Every class has a category (the match is exhaustive; this only touches each).
        for c in ALL_CLASSES {
            let _ = recall_category(c);
        }
    }

    #[test]
    fn paper_queries_map_to_expected_classes() {
        let e = QueryProfile::for_text("electronics");
        assert_eq!(e.paper, Some(PaperQuery::Electronics));
        for c in [Phone, Charger, Laptop, Keyboard, Cable] {
            assert!(matches!(e.classify(c, None), Some(Match::Target(_))), "{c:?}");
        }
        assert_eq!(e.classify(Monitor, None), Some(Match::LookAlike(1.0)));
        assert_eq!(e.classify(Mug, None), None);
        // Figure 4: a poster of a keyboard is electronics; a poster of a mug is not.
        assert!(matches!(e.classify(Poster, Some(Keyboard)), Some(Match::Poster(_))));
        assert_eq!(e.classify(Poster, Some(Mug)), None);
        assert_eq!(e.classify(Poster, None), None);

        let t = QueryProfile::for_text("Trash");
        assert_eq!(targets(&t), vec![Trash, SodaBottle, Paper, Bottle]);
        assert!(matches!(t.classify(Bin, None), Some(Match::LookAlike(_))));

        let cl = QueryProfile::for_text("  clothing ");
        assert!(targets(&cl).contains(&Jacket) && targets(&cl).contains(&Blanket));
        assert!(matches!(cl.classify(Person, None), Some(Match::LookAlike(_))));

        let d = QueryProfile::for_text("dishes");
        assert_eq!(targets(&d)[..2], [Dish, Mug]);
        assert!(d.lookalikes.is_empty());

        let s = QueryProfile::for_text("small items");
        assert!(targets(&s).contains(&Phone) && !targets(&s).contains(&Backpack));
        assert!(matches!(s.classify(Lamp, None), Some(Match::LookAlike(_))));

        let g = QueryProfile::for_text("general clutter");
        assert!(targets(&g).contains(&Backpack) && targets(&g).contains(&Toy));
        // Every poster is clutter, whatever it shows.
        assert_eq!(g.classify(Poster, None), Some(Match::Poster(0.9)));
        assert_eq!(g.classify(Poster, Some(Book)), Some(Match::Poster(1.0)));
        assert!(g.target_recall_scale < 0.5);
        for q in PaperQuery::ALL {
            assert_eq!(QueryProfile::for_text(q.text()).paper, Some(q));
            assert!(!QueryProfile::paper(q).matches_nothing());
        }
    }

    #[test]
    fn class_names_and_synonyms_fall_back() {
        assert_eq!(targets(&QueryProfile::for_text("mug")), vec![Mug]);
        assert_eq!(targets(&QueryProfile::for_text("Mugs")), vec![Mug]);
        assert_eq!(targets(&QueryProfile::for_text("backpacks")), vec![Backpack]);
        assert_eq!(targets(&QueryProfile::for_text("soda bottles")), vec![SodaBottle]);
        assert_eq!(targets(&QueryProfile::for_text("lunch boxes")), vec![LunchBox]);
        assert_eq!(targets(&QueryProfile::for_text("wiring")), vec![Cable]);
        assert_eq!(targets(&QueryProfile::for_text("outerwear")), vec![Jacket, Hat, Glove]);
        assert_eq!(targets(&QueryProfile::for_text("glasses")), Vec::<ObjectClass>::new());
        let k = QueryProfile::for_text("keyboard");
        assert!(matches!(k.classify(Poster, Some(Keyboard)), Some(Match::Poster(_))));
        assert!(matches!(k.classify(Monitor, None), Some(Match::LookAlike(_))));
        let none = QueryProfile::for_text("unicorn");
        assert!(none.matches_nothing());
        assert_eq!(none.classify(Poster, Some(Keyboard)), None);
        assert_eq!(none.classify(Laptop, None), None);
    }

    #[test]
    fn normalize_and_singular() {
        assert_eq!(normalize("  General   Clutter! "), "general clutter");
        assert_eq!(normalize("soda-bottle"), "soda bottle");
        assert_eq!(singular("batteries"), "battery");
        assert_eq!(singular("dishes"), "dish");
        assert_eq!(singular("boxes"), "box");
        assert_eq!(singular("glass"), "glass");
        assert_eq!(singular("hats"), "hat");
    }
}
