//! SUMO's vehicle classes and the `allow` / `disallow` permissions of a lane.

use std::fmt;

/// One SUMO vehicle class (`vClass`), as the SUMO documentation lists them.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub enum VehicleClass {
    Private,
    Emergency,
    Authority,
    Army,
    Vip,
    Passenger,
    Hov,
    Taxi,
    Bus,
    Coach,
    Delivery,
    Truck,
    Trailer,
    Tram,
    RailUrban,
    Rail,
    RailElectric,
    RailFast,
    Motorcycle,
    Moped,
    Bicycle,
    Pedestrian,
    Evehicle,
    Ship,
    Container,
    CableCar,
    Subway,
    Aircraft,
    Wheelchair,
    Scooter,
    Drone,
    Custom1,
    Custom2,
}

impl VehicleClass {
    /// Every class, in SUMO's order.
    pub const ALL: [VehicleClass; 33] = [
        VehicleClass::Private,
        VehicleClass::Emergency,
        VehicleClass::Authority,
        VehicleClass::Army,
        VehicleClass::Vip,
        VehicleClass::Passenger,
        VehicleClass::Hov,
        VehicleClass::Taxi,
        VehicleClass::Bus,
        VehicleClass::Coach,
        VehicleClass::Delivery,
        VehicleClass::Truck,
        VehicleClass::Trailer,
        VehicleClass::Tram,
        VehicleClass::RailUrban,
        VehicleClass::Rail,
        VehicleClass::RailElectric,
        VehicleClass::RailFast,
        VehicleClass::Motorcycle,
        VehicleClass::Moped,
        VehicleClass::Bicycle,
        VehicleClass::Pedestrian,
        VehicleClass::Evehicle,
        VehicleClass::Ship,
        VehicleClass::Container,
        VehicleClass::CableCar,
        VehicleClass::Subway,
        VehicleClass::Aircraft,
        VehicleClass::Wheelchair,
        VehicleClass::Scooter,
        VehicleClass::Drone,
        VehicleClass::Custom1,
        VehicleClass::Custom2,
    ];

    /// The name SUMO writes (`passenger`, `rail_urban`, ...).
    pub fn as_str(self) -> &'static str {
        match self {
            VehicleClass::Private => "private",
            VehicleClass::Emergency => "emergency",
            VehicleClass::Authority => "authority",
            VehicleClass::Army => "army",
            VehicleClass::Vip => "vip",
            VehicleClass::Passenger => "passenger",
            VehicleClass::Hov => "hov",
            VehicleClass::Taxi => "taxi",
            VehicleClass::Bus => "bus",
            VehicleClass::Coach => "coach",
            VehicleClass::Delivery => "delivery",
            VehicleClass::Truck => "truck",
            VehicleClass::Trailer => "trailer",
            VehicleClass::Tram => "tram",
            VehicleClass::RailUrban => "rail_urban",
            VehicleClass::Rail => "rail",
            VehicleClass::RailElectric => "rail_electric",
            VehicleClass::RailFast => "rail_fast",
            VehicleClass::Motorcycle => "motorcycle",
            VehicleClass::Moped => "moped",
            VehicleClass::Bicycle => "bicycle",
            VehicleClass::Pedestrian => "pedestrian",
            VehicleClass::Evehicle => "evehicle",
            VehicleClass::Ship => "ship",
            VehicleClass::Container => "container",
            VehicleClass::CableCar => "cable_car",
            VehicleClass::Subway => "subway",
            VehicleClass::Aircraft => "aircraft",
            VehicleClass::Wheelchair => "wheelchair",
            VehicleClass::Scooter => "scooter",
            VehicleClass::Drone => "drone",
            VehicleClass::Custom1 => "custom1",
            VehicleClass::Custom2 => "custom2",
        }
    }

    /// The class for a SUMO name, including the deprecated aliases SUMO
    /// still reads (`public_transport`, `lightrail`, ...).
    pub fn from_sumo_name(name: &str) -> Option<VehicleClass> {
        let alias = match name {
            "public_emergency" => Some(VehicleClass::Emergency),
            "public_authority" => Some(VehicleClass::Authority),
            "public_army" => Some(VehicleClass::Army),
            "public_transport" => Some(VehicleClass::Bus),
            "transport" => Some(VehicleClass::Truck),
            "lightrail" => Some(VehicleClass::Tram),
            "cityrail" => Some(VehicleClass::RailUrban),
            "rail_slow" => Some(VehicleClass::Rail),
            _ => None,
        };
        alias.or_else(|| VehicleClass::ALL.into_iter().find(|c| c.as_str() == name))
    }

    fn bit(self) -> u64 {
        1u64 << (self as u32)
    }
}

impl fmt::Display for VehicleClass {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.as_str())
    }
}

/// A set of vehicle classes: the classes a lane permits.
#[derive(Clone, Copy, PartialEq, Eq, Hash, Default)]
pub struct VehicleClasses(u64);

impl VehicleClasses {
    /// No class at all (`disallow="all"`).
    pub const NONE: VehicleClasses = VehicleClasses(0);

    /// Every class (a lane without `allow` or `disallow`).
    pub fn all() -> VehicleClasses {
        VehicleClass::ALL
            .into_iter()
            .fold(VehicleClasses::NONE, |set, c| set.with(c))
    }

    /// This set with `class` added.
    pub fn with(self, class: VehicleClass) -> VehicleClasses {
        VehicleClasses(self.0 | class.bit())
    }

    /// This set with `class` removed.
    pub fn without(self, class: VehicleClass) -> VehicleClasses {
        VehicleClasses(self.0 & !class.bit())
    }

    pub fn contains(self, class: VehicleClass) -> bool {
        self.0 & class.bit() != 0
    }

    pub fn is_empty(self) -> bool {
        self.0 == 0
    }

    /// The classes in the set, in SUMO's order.
    pub fn iter(self) -> impl Iterator<Item = VehicleClass> {
        VehicleClass::ALL
            .into_iter()
            .filter(move |c| self.contains(*c))
    }

    /// True where some class other than pedestrians and wheelchairs may use
    /// the lane: the lanes that belong to the drivable area.
    pub fn has_vehicles(self) -> bool {
        self.without(VehicleClass::Pedestrian)
            .without(VehicleClass::Wheelchair)
            .0
            != 0
    }

    /// Resolves a lane's `allow` / `disallow` attributes as SUMO does:
    /// neither means every class; `allow` lists the permitted classes;
    /// `disallow` removes classes from all of them; `all` names every class.
    /// The name of an unknown class is returned as the error.
    pub fn from_permissions(
        allow: Option<&str>,
        disallow: Option<&str>,
    ) -> Result<VehicleClasses, String> {
        match (allow, disallow) {
            (None, None) => Ok(VehicleClasses::all()),
            (Some(allow), _) => parse_list(allow),
            (None, Some(disallow)) => {
                let removed = parse_list(disallow)?;
                Ok(VehicleClasses(VehicleClasses::all().0 & !removed.0))
            }
        }
    }
}

fn parse_list(list: &str) -> Result<VehicleClasses, String> {
    let mut set = VehicleClasses::NONE;
    for name in list.split_whitespace() {
        match name {
            "all" => set = VehicleClasses::all(),
            // `ignoring` vehicles ignore permissions; it is not a lane's class.
            "ignoring" => {}
            _ => match VehicleClass::from_sumo_name(name) {
                Some(class) => set = set.with(class),
                None => return Err(name.to_owned()),
            },
        }
    }
    Ok(set)
}

impl fmt::Debug for VehicleClasses {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.debug_set().entries(self.iter()).finish()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn permissions_resolve_like_sumo() {
        assert_eq!(
            VehicleClasses::from_permissions(None, None),
            Ok(VehicleClasses::all())
        );
        let bikes = VehicleClasses::from_permissions(Some("bicycle"), None);
        assert_eq!(bikes, Ok(VehicleClasses::NONE.with(VehicleClass::Bicycle)));
        let no_peds = VehicleClasses::from_permissions(None, Some("pedestrian tram"));
        assert_eq!(
            no_peds,
            Ok(VehicleClasses::all()
                .without(VehicleClass::Pedestrian)
                .without(VehicleClass::Tram))
        );
        assert_eq!(
            VehicleClasses::from_permissions(None, Some("all")),
            Ok(VehicleClasses::NONE)
        );
        assert_eq!(
            VehicleClasses::from_permissions(Some("car"), None),
            Err("car".to_owned())
        );
    }

    #[test]
    fn names_round_trip() {
        for class in VehicleClass::ALL {
            assert_eq!(VehicleClass::from_sumo_name(class.as_str()), Some(class));
        }
        assert_eq!(
            VehicleClass::from_sumo_name("public_transport"),
            Some(VehicleClass::Bus)
        );
    }

    #[test]
    fn sidewalks_are_not_drivable() {
        let walk = VehicleClasses::from_permissions(Some("pedestrian"), None);
        assert_eq!(walk.map(VehicleClasses::has_vehicles), Ok(false));
        assert!(VehicleClasses::all().has_vehicles());
    }
}
