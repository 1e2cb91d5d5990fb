//! Object classes of the synthetic world and the per-run object table: the vocabulary shared
//! by the renderer (which writes object ids per pixel), the ground truth files, and the
//! simulated detector (which maps text queries to classes and ids to classes).

use serde::{Deserialize, Serialize};

/// What an object is. Structure and furniture are static scenery; the rest are the small
/// things the paper's queries look for, plus people and posters (pictures of things).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum ObjectClass {
    // Structure.
    /// Room wall.
    Wall,
    /// Floor.
    Floor,
    /// Ceiling.
    Ceiling,
    /// Door.
    Door,
    /// Window.
    Window,
    // Furniture.
    /// Desk.
    Desk,
    /// Table (dining, coffee).
    Table,
    /// Shelf or bookcase.
    Shelf,
    /// Sofa.
    Sofa,
    /// Chair.
    Chair,
    /// Cabinet or sideboard.
    Cabinet,
    /// Lamp.
    Lamp,
    /// Potted plant (a common look-alike for "clutter").
    Plant,
    /// Monitor or TV (static electronics: look-alike for "electronics").
    Monitor,
    /// Bin (static; look-alike for "trash").
    Bin,
    // Things (what changes).
    /// Shirts, trousers, scarves.
    Clothing,
    /// Jacket or coat.
    Jacket,
    /// Hat or cap.
    Hat,
    /// Gloves.
    Glove,
    /// Blanket.
    Blanket,
    /// Plates, bowls.
    Dish,
    /// Mug or cup.
    Mug,
    /// Toy.
    Toy,
    /// Cable.
    Cable,
    /// Book.
    Book,
    /// Paper, documents.
    Paper,
    /// Notepad.
    Notepad,
    /// Phone.
    Phone,
    /// Charger or power bank.
    Charger,
    /// Laptop.
    Laptop,
    /// Keyboard.
    Keyboard,
    /// Bag or handbag.
    Bag,
    /// Backpack.
    Backpack,
    /// Soda bottle or can.
    SodaBottle,
    /// Water bottle.
    Bottle,
    /// Lunch box.
    LunchBox,
    /// Crumpled paper, wrappers.
    Trash,
    // Others.
    /// A person (walking or sitting).
    Person,
    /// A wall poster; what it depicts is in [`ObjectInfo::depicts`].
    Poster,
}

impl ObjectClass {
    /// Stable lower-case name (the serde name).
    pub fn name(self) -> String {
        serde_json::to_value(self).ok().and_then(|v| v.as_str().map(str::to_owned)).unwrap_or_default()
    }

    /// Walls, floor, ceiling, doors, windows.
    pub fn is_structure(self) -> bool {
        matches!(self, Self::Wall | Self::Floor | Self::Ceiling | Self::Door | Self::Window)
    }

    /// Furniture and other static scenery (never a change by itself, may be shifted a little).
    pub fn is_furniture(self) -> bool {
        matches!(
            self,
            Self::Desk
                | Self::Table
                | Self::Shelf
                | Self::Sofa
                | Self::Chair
                | Self::Cabinet
                | Self::Lamp
                | Self::Plant
                | Self::Monitor
                | Self::Bin
        )
    }
}

/// How an object differs from the site's baseline run.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum ChangeKind {
    /// Same as in the baseline (possibly under different light).
    Unchanged,
    /// Not in the baseline: a change to find.
    Added,
    /// In the baseline, gone in this run (listed in the truth with no pixels).
    Removed,
    /// In the baseline, moved by a few centimetres (not a change to report).
    MovedSlightly,
    /// Furniture shifted a little (not a change to report).
    Shifted,
    /// A person present in this run (not a change to report; transient).
    Transient,
}

/// One object of a run, as the ground truth lists it.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ObjectInfo {
    /// Id written into the id image (1..; 0 = nothing).
    pub id: u16,
    /// Stable name across the runs of a site (e.g. `mug-3`), so runs can be compared.
    pub name: String,
    /// Class.
    pub class: ObjectClass,
    /// For posters: the class of thing the picture shows (fools the detector).
    pub depicts: Option<ObjectClass>,
    /// Centre of the object's box in the world frame, metres.
    pub centre_world_m: [f64; 3],
    /// Size of the box along its own axes (world x, y, z turned by `yaw_rad` about z), metres;
    /// `yaw_rad == 0` makes it axis-aligned.
    pub extent_m: [f64; 3],
    /// Rotation of the box about world z, radians.
    pub yaw_rad: f64,
    /// Relation to the baseline.
    pub change: ChangeKind,
}

/// The objects of one run, indexed by id.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct ObjectTable {
    /// Objects in id order; `objects[i].id == i + 1`.
    pub objects: Vec<ObjectInfo>,
}

impl ObjectTable {
    /// The object with `id`, `None` for 0 or unknown ids.
    pub fn get(&self, id: u16) -> Option<&ObjectInfo> {
        let i = usize::from(id).checked_sub(1)?;
        self.objects.get(i).filter(|o| o.id == id)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn names_and_lookup() {
        assert_eq!(ObjectClass::SodaBottle.name(), "soda_bottle");
        assert!(ObjectClass::Wall.is_structure());
        assert!(ObjectClass::Monitor.is_furniture());
        let t = ObjectTable {
            objects: vec![ObjectInfo {
                id: 1,
                name: "mug-1".into(),
                class: ObjectClass::Mug,
                depicts: None,
                centre_world_m: [1.0, 2.0, 0.8],
                extent_m: [0.08, 0.08, 0.1],
                yaw_rad: 0.0,
                change: ChangeKind::Added,
            }],
        };
        assert_eq!(t.get(1).map(|o| o.class), Some(ObjectClass::Mug));
        assert!(t.get(0).is_none() && t.get(2).is_none());
    }
}
