use std::fmt;
use std::str::FromStr;

use serde::{Deserialize, Serialize};

/// KITTI object types. Tracking files spell the seated person `Person` (676 real rows), the
/// devkit `Person_sitting`; both read as [`ObjectClass::PersonSitting`].
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord, Serialize, Deserialize)]
pub enum ObjectClass {
    Car,
    Van,
    Truck,
    Pedestrian,
    PersonSitting,
    Cyclist,
    Tram,
    Misc,
    DontCare,
}

impl ObjectClass {
    /// The four SOT benchmark classes, in the order papers report them.
    pub const SOT: [ObjectClass; 4] = [
        ObjectClass::Car,
        ObjectClass::Pedestrian,
        ObjectClass::Van,
        ObjectClass::Cyclist,
    ];

    pub fn as_str(&self) -> &'static str {
        match self {
            ObjectClass::Car => "Car",
            ObjectClass::Van => "Van",
            ObjectClass::Truck => "Truck",
            ObjectClass::Pedestrian => "Pedestrian",
            ObjectClass::PersonSitting => "Person_sitting",
            ObjectClass::Cyclist => "Cyclist",
            ObjectClass::Tram => "Tram",
            ObjectClass::Misc => "Misc",
            ObjectClass::DontCare => "DontCare",
        }
    }
}

impl ObjectClass {
    /// The spelling the real tracking `label_02` files use (`Person` for the seated person).
    pub fn tracking_name(&self) -> &'static str {
        match self {
            ObjectClass::PersonSitting => "Person",
            other => other.as_str(),
        }
    }
}

impl fmt::Display for ObjectClass {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.as_str())
    }
}

impl FromStr for ObjectClass {
    type Err = String;

    fn from_str(s: &str) -> Result<Self, Self::Err> {
        Ok(match s {
            "Car" => ObjectClass::Car,
            "Van" => ObjectClass::Van,
            "Truck" => ObjectClass::Truck,
            "Pedestrian" => ObjectClass::Pedestrian,
            "Person_sitting" | "Person" => ObjectClass::PersonSitting,
            "Cyclist" => ObjectClass::Cyclist,
            "Tram" => ObjectClass::Tram,
            "Misc" => ObjectClass::Misc,
            "DontCare" => ObjectClass::DontCare,
            other => {
                return Err(format!(
                    "unknown object class '{other}' (expected one of Car, Van, Truck, Pedestrian, \
                     Person_sitting, Person, Cyclist, Tram, Misc, DontCare)"
                ));
            }
        })
    }
}

/// Which tracklets an evaluation takes: one class by exact match (Van is never merged into Car),
/// or Open3DSOT's `All` = Car ∪ Van ∪ Pedestrian ∪ Cyclist.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ClassFilter {
    Only(ObjectClass),
    All,
}

impl ClassFilter {
    pub fn accepts(&self, class: ObjectClass) -> bool {
        match self {
            ClassFilter::Only(c) => *c == class,
            ClassFilter::All => ObjectClass::SOT.contains(&class),
        }
    }

    /// The classes this filter reports separately.
    pub fn classes(&self) -> Vec<ObjectClass> {
        match self {
            ClassFilter::Only(c) => vec![*c],
            ClassFilter::All => ObjectClass::SOT.to_vec(),
        }
    }
}

impl FromStr for ClassFilter {
    type Err = String;

    fn from_str(s: &str) -> Result<Self, Self::Err> {
        if s == "All" {
            return Ok(ClassFilter::All);
        }
        let class: ObjectClass = s.parse()?;
        if class == ObjectClass::DontCare {
            return Err("DontCare regions cannot be tracked".to_string());
        }
        Ok(ClassFilter::Only(class))
    }
}

impl fmt::Display for ClassFilter {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            ClassFilter::Only(c) => c.fmt(f),
            ClassFilter::All => f.write_str("All"),
        }
    }
}
