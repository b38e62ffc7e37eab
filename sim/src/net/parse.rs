//! Streaming `.net.xml` reader: the elements a [`super::RoadMap`] needs
//! (`location`, `edge`/`lane`, `junction`, `connection`); everything else
//! (traffic-light programs, roundabouts, params, ...) is skipped.

use std::fs::File;
use std::io::{BufRead, BufReader};
use std::path::Path;

use flate2::bufread::MultiGzDecoder;
use quick_xml::events::{BytesStart, Event};
use quick_xml::{Reader, XmlVersion};

use super::{
    EdgeFunction, EdgeId, Junction, JunctionId, Lane, LaneId, Location, NetError, SignalLink,
    VehicleClasses, DEFAULT_LANE_WIDTH_M,
};

/// What the file holds, before the lanes are linked and indexed.
pub(super) struct ParsedNet {
    pub location: Location,
    pub lanes: Vec<Lane>,
    pub junctions: Vec<Junction>,
    /// `(from lane, to lane)` pairs, `to` being the `via` lane where given.
    pub connections: Vec<(LaneId, LaneId)>,
    /// The signal-controlled connections: `(from lane, to or via lane,
    /// the link)`.
    pub signal_links: Vec<(LaneId, LaneId, SignalLink)>,
}

const GZIP_MAGIC: [u8; 2] = [0x1f, 0x8b];

pub(super) fn read_file(path: &Path) -> Result<ParsedNet, NetError> {
    let io_error = |source| NetError::Io {
        path: path.to_owned(),
        source,
    };
    let file = File::open(path).map_err(io_error)?;
    let mut reader = BufReader::new(file);
    let is_gzip = reader
        .fill_buf()
        .map_err(io_error)?
        .starts_with(&GZIP_MAGIC);
    if is_gzip {
        read(BufReader::new(MultiGzDecoder::new(reader)), path)
    } else {
        read(reader, path)
    }
}

pub(super) fn read(input: impl BufRead, path: &Path) -> Result<ParsedNet, NetError> {
    let mut parser = Parser {
        path,
        reader: Reader::from_reader(input),
        net: ParsedNet {
            location: Location::default(),
            lanes: Vec::new(),
            junctions: Vec::new(),
            connections: Vec::new(),
            signal_links: Vec::new(),
        },
        edge: None,
        open: Vec::new(),
    };
    parser.run()?;
    Ok(parser.net)
}

struct CurrentEdge {
    id: EdgeId,
    function: EdgeFunction,
}

struct Parser<'p, R> {
    path: &'p Path,
    reader: Reader<R>,
    net: ParsedNet,
    edge: Option<CurrentEdge>,
    /// The elements opened and not yet closed, outermost first: a file that
    /// ends while this is not empty was cut short.
    open: Vec<OpenElement>,
}

/// An element whose end tag has not been read yet.
struct OpenElement {
    name: Box<str>,
    id: Option<Box<str>>,
    /// Byte offset of its start tag.
    position: u64,
}

/// The attributes of one element, values unescaped.
struct Attrs {
    element: &'static str,
    items: Vec<(String, String)>,
}

impl Attrs {
    fn get(&self, key: &str) -> Option<&str> {
        self.items
            .iter()
            .find(|(k, _)| k == key)
            .map(|(_, v)| v.as_str())
    }

    fn id(&self) -> Option<Box<str>> {
        self.get("id").map(Box::from)
    }
}

impl<R: BufRead> Parser<'_, R> {
    fn run(&mut self) -> Result<(), NetError> {
        let mut buf = Vec::new();
        let mut seen_root = false;
        loop {
            let event = self.reader.read_event_into(&mut buf);
            let event = match event {
                Ok(event) => event,
                Err(source) => return Err(self.xml_error(source)),
            };
            let is_start = matches!(event, Event::Start(_));
            match event {
                Event::Start(e) | Event::Empty(e) if !seen_root => {
                    if e.local_name().as_ref() != "net" {
                        return Err(self.not_a_network());
                    }
                    seen_root = true;
                    if is_start {
                        self.open_element(&e);
                    }
                }
                Event::Start(e) => {
                    let e = e.into_owned();
                    self.open_element(&e);
                    self.element(&e, true)?;
                }
                Event::Empty(e) => {
                    let e = e.into_owned();
                    self.element(&e, false)?;
                }
                Event::End(e) => {
                    // quick-xml checks that end tags match their start tags.
                    self.open.pop();
                    if e.local_name().as_ref() == "edge" {
                        self.edge = None;
                    }
                }
                Event::Eof => break,
                _ => {}
            }
            buf.clear();
        }
        if !seen_root {
            return Err(self.not_a_network());
        }
        // The innermost open element is where the file was cut.
        if let Some(open) = self.open.pop() {
            return Err(NetError::Unclosed {
                path: self.path.to_owned(),
                element: open.name,
                id: open.id,
                position: open.position,
                depth: self.open.len() + 1,
            });
        }
        Ok(())
    }

    /// Remembers a start tag until its end tag is read.
    fn open_element(&mut self, e: &BytesStart<'_>) {
        let name = Box::from(e.local_name().as_ref());
        let id = e
            .try_get_attribute("id")
            .ok()
            .flatten()
            .map(|a| Box::from(a.value.as_ref()));
        // The reader stands just after the start tag.
        let position = self.reader.buffer_position();
        self.open.push(OpenElement { name, id, position });
    }

    fn element(&mut self, e: &BytesStart<'_>, has_children: bool) -> Result<(), NetError> {
        match e.local_name().as_ref() {
            "location" => {
                let attrs = self.attrs(e, "location")?;
                self.net.location = self.location(&attrs)?;
            }
            "edge" => {
                let attrs = self.attrs(e, "edge")?;
                let id = self.required(&attrs, "id")?;
                let function = match attrs.get("function") {
                    None => EdgeFunction::Normal,
                    Some(f) => EdgeFunction::from_sumo(f).ok_or_else(|| {
                        self.bad(&attrs, "function", f, "not a SUMO edge function")
                    })?,
                };
                self.edge = has_children.then(|| CurrentEdge {
                    id: EdgeId::new(id),
                    function,
                });
            }
            "lane" => {
                let attrs = self.attrs(e, "lane")?;
                let lane = self.lane(&attrs)?;
                self.net.lanes.push(lane);
            }
            "junction" => {
                let attrs = self.attrs(e, "junction")?;
                // Internal junctions are waiting points inside a junction,
                // without an outline of their own.
                if attrs.get("type") != Some("internal") {
                    let junction = self.junction(&attrs)?;
                    self.net.junctions.push(junction);
                }
            }
            "connection" => {
                let attrs = self.attrs(e, "connection")?;
                let from = self.required(&attrs, "from")?;
                let from_lane: usize = self.number(&attrs, "fromLane")?;
                let to = self.required(&attrs, "to")?;
                let to_lane: usize = self.number(&attrs, "toLane")?;
                let next = match attrs.get("via") {
                    Some(via) => LaneId::new(via),
                    None => LaneId::new(&format!("{to}_{to_lane}")),
                };
                let from = LaneId::new(&format!("{from}_{from_lane}"));
                if let (Some(tls), Some(index)) = (attrs.get("tl"), attrs.get("linkIndex")) {
                    if let Ok(link_index) = index.parse::<usize>() {
                        let link = SignalLink {
                            tls: tls.to_owned(),
                            link_index,
                            straight: attrs.get("dir") == Some("s"),
                        };
                        self.net
                            .signal_links
                            .push((from.clone(), next.clone(), link));
                    }
                }
                self.net.connections.push((from, next));
            }
            _ => {}
        }
        Ok(())
    }

    fn lane(&self, attrs: &Attrs) -> Result<Lane, NetError> {
        let id = self.required(attrs, "id")?;
        let Some(edge) = &self.edge else {
            return Err(NetError::LaneOutsideEdge {
                path: self.path.to_owned(),
                id: id.to_owned(),
            });
        };
        let index: usize = self.number(attrs, "index")?;
        let speed_mps: f64 = self.number(attrs, "speed")?;
        let length_m: f64 = self.number(attrs, "length")?;
        let width_m = match attrs.get("width") {
            None => DEFAULT_LANE_WIDTH_M,
            Some(_) => self.number(attrs, "width")?,
        };
        for (name, value) in [
            ("speed", speed_mps),
            ("length", length_m),
            ("width", width_m),
        ] {
            if !(value.is_finite() && value >= 0.0) {
                return Err(self.bad(attrs, name, &value.to_string(), "must be finite and >= 0"));
            }
        }
        let centerline = self.shape(attrs, "shape", 2)?;
        let allowed = VehicleClasses::from_permissions(attrs.get("allow"), attrs.get("disallow"))
            .map_err(|unknown| {
            let key = if attrs.get("allow").is_some() {
                "allow"
            } else {
                "disallow"
            };
            let value = attrs.get(key).unwrap_or_default();
            self.bad(
                attrs,
                key,
                value,
                &format!("unknown vehicle class `{unknown}`"),
            )
        })?;
        Ok(Lane {
            id: LaneId::new(id),
            edge: edge.id.clone(),
            function: edge.function,
            index,
            centerline,
            width_m,
            speed_mps,
            length_m,
            allowed,
            successors: Vec::new(),
            predecessors: Vec::new(),
            signals: Vec::new(),
        })
    }

    fn junction(&self, attrs: &Attrs) -> Result<Junction, NetError> {
        let id = self.required(attrs, "id")?;
        let x: f64 = self.number(attrs, "x")?;
        let y: f64 = self.number(attrs, "y")?;
        let mut outline = match attrs.get("shape") {
            Some(_) => self.shape(attrs, "shape", 0)?,
            None => Vec::new(),
        };
        // SUMO closes junction polygons by repeating the first point.
        if outline.len() > 1 && outline.first() == outline.last() {
            outline.pop();
        }
        Ok(Junction {
            id: JunctionId::new(id),
            kind: attrs.get("type").unwrap_or("unknown").to_owned(),
            position: [x, y],
            outline,
        })
    }

    fn location(&self, attrs: &Attrs) -> Result<Location, NetError> {
        let numbers = |key: &'static str, n: usize| -> Result<Vec<f64>, NetError> {
            let Some(value) = attrs.get(key) else {
                return Ok(vec![0.0; n]);
            };
            let parsed: Option<Vec<f64>> = value
                .split(',')
                .map(|s| s.trim().parse::<f64>().ok().filter(|v| v.is_finite()))
                .collect();
            match parsed {
                Some(v) if v.len() == n => Ok(v),
                _ => Err(self.bad(
                    attrs,
                    key,
                    value,
                    &format!("expected {n} comma-separated numbers"),
                )),
            }
        };
        let offset = numbers("netOffset", 2)?;
        let conv = numbers("convBoundary", 4)?;
        let orig = numbers("origBoundary", 4)?;
        Ok(Location {
            net_offset_m: [offset[0], offset[1]],
            conv_boundary_m: [conv[0], conv[1], conv[2], conv[3]],
            orig_boundary: [orig[0], orig[1], orig[2], orig[3]],
            proj_parameter: attrs.get("projParameter").unwrap_or("!").to_owned(),
        })
    }

    /// A SUMO shape: space-separated `x,y` or `x,y,z` points (z dropped).
    fn shape(
        &self,
        attrs: &Attrs,
        key: &'static str,
        min_points: usize,
    ) -> Result<Vec<[f64; 2]>, NetError> {
        let value = self.required(attrs, key)?;
        let mut points = Vec::new();
        for (i, token) in value.split_whitespace().enumerate() {
            let coords: Option<Vec<f64>> = token
                .split(',')
                .map(|s| s.parse::<f64>().ok().filter(|v| v.is_finite()))
                .collect();
            match coords.as_deref() {
                Some([x, y]) | Some([x, y, _]) => points.push([*x, *y]),
                _ => {
                    return Err(self.bad(
                        attrs,
                        key,
                        value,
                        &format!("point {i} `{token}` is not `x,y` or `x,y,z`"),
                    ))
                }
            }
        }
        if points.len() < min_points {
            return Err(self.bad(
                attrs,
                key,
                value,
                &format!(
                    "a shape needs at least {min_points} points, found {}",
                    points.len()
                ),
            ));
        }
        Ok(points)
    }

    fn attrs(&self, e: &BytesStart<'_>, element: &'static str) -> Result<Attrs, NetError> {
        let mut items = Vec::new();
        for attr in e.attributes() {
            let attr = attr.map_err(|err| self.xml_error(err.into()))?;
            let value = attr
                .normalized_value(XmlVersion::Implicit1_0)
                .map_err(|err| self.xml_error(err))?;
            items.push((attr.key.as_ref().to_owned(), value.into_owned()));
        }
        Ok(Attrs { element, items })
    }

    fn required<'a>(&self, attrs: &'a Attrs, key: &'static str) -> Result<&'a str, NetError> {
        attrs.get(key).ok_or_else(|| NetError::MissingAttribute {
            path: self.path.to_owned(),
            element: attrs.element,
            id: attrs.id(),
            attribute: key,
        })
    }

    fn number<T: std::str::FromStr>(&self, attrs: &Attrs, key: &'static str) -> Result<T, NetError>
    where
        T::Err: std::fmt::Display,
    {
        let value = self.required(attrs, key)?;
        value
            .trim()
            .parse::<T>()
            .map_err(|err| self.bad(attrs, key, value, &err.to_string()))
    }

    fn bad(&self, attrs: &Attrs, key: &'static str, value: &str, problem: &str) -> NetError {
        NetError::BadAttribute {
            path: self.path.to_owned(),
            element: attrs.element,
            id: attrs.id(),
            attribute: key,
            value: shorten(value).into_boxed_str(),
            problem: Box::from(problem),
        }
    }

    fn xml_error(&self, source: quick_xml::Error) -> NetError {
        NetError::Xml {
            path: self.path.to_owned(),
            position: self.reader.error_position(),
            source,
        }
    }

    fn not_a_network(&self) -> NetError {
        NetError::NotANetwork {
            path: self.path.to_owned(),
        }
    }
}

/// Long attribute values (shapes) cut for error messages.
fn shorten(value: &str) -> String {
    const MAX_CHARS: usize = 120;
    if value.chars().count() <= MAX_CHARS {
        value.to_owned()
    } else {
        let head: String = value.chars().take(MAX_CHARS).collect();
        format!("{head}...")
    }
}
