//! A map as a graph for other tools: `topomap export`'s formats. Each node is written with its position and,
//! where known, its [`NodeFacts`](crate::graph::NodeFacts) (frames won, majority label, predicted place); edges are the map's
//! undirected edges, each once, lower node first. The schemas are documented in `docs/formats.md`.
//!
//! - JSON: `{"params", "nodes": [{"node", "position", "c", "delta", facts…}], "edges": [[a, b], …]}`;
//! - CSV: one row per node (`node`, `x`, `y`[, `z`], facts…, `c_0`…, `delta_0`…), and an edges file
//!   (`source`, `target`, `length`);
//! - GraphML: node attributes `x`, `y`[, `z`] and the facts, edge attribute `length` (metres);
//! - node-link: networkx's `node_link_data` layout (`directed`, `multigraph`, `graph`, `nodes` with `id`,
//!   `edges` with `source` and `target`), with the GraphML attributes.

use std::fmt::Write as _;
use std::io::Write;

use anyhow::Result;
use serde::Serialize;
use serde_json::{json, Value};
use topomap_mapper::{Map, Params};

/// What is known about one node besides its vectors; each field is `None` when its source was not given.
#[derive(Debug, Clone, Default, PartialEq, Serialize)]
pub struct NodeFacts {
    /// How many frames of the inputs the node wins on the finished map.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub frames: Option<usize>,
    /// The majority label of those frames.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub label: Option<String>,
    /// The place the place model predicts from the node's consolidated features.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub place: Option<String>,
    /// The model's probability of that place.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub place_probability: Option<f32>,
}

/// The names of the position coordinates.
const AXES: [&str; 3] = ["x", "y", "z"];

#[derive(Serialize)]
struct ExportJson<'a> {
    params: Params,
    nodes: Vec<NodeJson<'a>>,
    edges: Vec<[usize; 2]>,
}

#[derive(Serialize)]
struct NodeJson<'a> {
    node: usize,
    position: &'a [f64],
    c: &'a [f32],
    delta: &'a [f32],
    #[serde(flatten)]
    facts: &'a NodeFacts,
}

/// The facts of node `j`, or none known.
fn facts_of(facts: &[NodeFacts], j: usize) -> &NodeFacts {
    const UNKNOWN: &NodeFacts = &NodeFacts {
        frames: None,
        label: None,
        place: None,
        place_probability: None,
    };
    facts.get(j).unwrap_or(UNKNOWN)
}

/// The map as JSON, one line; `facts` may be empty (nothing known) or hold one entry per node.
pub fn write_json(map: &Map, facts: &[NodeFacts], out: &mut dyn Write) -> Result<()> {
    let nodes = (0..map.len())
        .map(|j| {
            let node = map.node(j);
            NodeJson {
                node: j,
                position: node.position,
                c: node.c,
                delta: node.delta,
                facts: facts_of(facts, j),
            }
        })
        .collect();
    let export = ExportJson {
        params: *map.params(),
        nodes,
        edges: map.edges().map(|(a, b)| [a, b]).collect(),
    };
    serde_json::to_writer(&mut *out, &export)?;
    writeln!(out)?;
    Ok(())
}

/// The columns of the facts some node has, in [`NodeFacts`] order.
fn fact_columns(facts: &[NodeFacts]) -> Vec<&'static str> {
    let any = |f: fn(&NodeFacts) -> bool| facts.iter().any(f);
    let mut columns = Vec::new();
    if any(|f| f.frames.is_some()) {
        columns.push("frames");
    }
    if any(|f| f.label.is_some()) {
        columns.push("label");
    }
    if any(|f| f.place.is_some()) {
        columns.extend(["place", "place_probability"]);
    }
    columns
}

/// A text cell as a spreadsheet will not run it: a cell starting with `=`, `+`, `-`, `@`, a tab or a carriage
/// return gets a leading `'` (OWASP's defence against CSV injection), so that a label `=cmd|' /C calc'!A0` stays
/// text. Only text cells pass through here; numbers (negative ones too) are written as they are.
pub fn csv_text(s: &str) -> String {
    if s.starts_with(['=', '+', '-', '@', '\t', '\r']) {
        format!("'{s}")
    } else {
        s.to_string()
    }
}

/// One fact as CSV text (labels through [`csv_text`]), empty when unknown.
fn fact_text(facts: &NodeFacts, column: &str) -> String {
    match column {
        "frames" => facts.frames.map(|n| n.to_string()),
        "label" => facts.label.as_deref().map(csv_text),
        "place" => facts.place.as_deref().map(csv_text),
        "place_probability" => facts.place_probability.map(|p| p.to_string()),
        _ => unreachable!("fact_columns lists only these"),
    }
    .unwrap_or_default()
}

/// The map as CSV: one row per node, `node`, the position, the known facts, c and δ (their columns named after
/// `feature_names` when there is one per feature, by index otherwise).
pub fn write_csv(
    map: &Map,
    facts: &[NodeFacts],
    feature_names: &[String],
    out: &mut dyn Write,
) -> Result<()> {
    let columns = fact_columns(facts);
    let names: Vec<String> = if feature_names.len() == map.feature_dims() {
        feature_names.to_vec()
    } else {
        (0..map.feature_dims()).map(|i| i.to_string()).collect()
    };
    let mut csv = csv::Writer::from_writer(out);
    let mut header = vec!["node".to_string()];
    header.extend(AXES[..map.position_dims()].iter().map(|s| s.to_string()));
    header.extend(columns.iter().map(|s| s.to_string()));
    header.extend(names.iter().map(|n| format!("c_{n}")));
    header.extend(names.iter().map(|n| format!("delta_{n}")));
    csv.write_record(&header)?;
    for j in 0..map.len() {
        let node = map.node(j);
        let mut row = vec![j.to_string()];
        row.extend(node.position.iter().map(f64::to_string));
        row.extend(columns.iter().map(|c| fact_text(facts_of(facts, j), c)));
        row.extend(node.c.iter().chain(node.delta).map(f32::to_string));
        csv.write_record(&row)?;
    }
    csv.flush()?;
    Ok(())
}

/// The length of edge a–b in metres.
fn length(map: &Map, a: usize, b: usize) -> f64 {
    let (p, q) = (map.node(a).position, map.node(b).position);
    p.iter()
        .zip(q)
        .map(|(u, v)| (u - v) * (u - v))
        .sum::<f64>()
        .sqrt()
}

/// The map's edges as CSV: `source`, `target`, `length` (metres), one row per edge.
pub fn write_edges_csv(map: &Map, out: &mut dyn Write) -> Result<()> {
    let mut csv = csv::Writer::from_writer(out);
    csv.write_record(["source", "target", "length"])?;
    for (a, b) in map.edges() {
        csv.write_record([a.to_string(), b.to_string(), length(map, a, b).to_string()])?;
    }
    csv.flush()?;
    Ok(())
}

/// A node's attributes in the graph formats, in order: coordinates by name, then the known facts.
struct Attributes(Vec<(&'static str, Value)>);

impl Attributes {
    fn of(map: &Map, facts: &[NodeFacts], j: usize) -> Attributes {
        let mut attrs: Vec<(&str, Value)> = AXES
            .iter()
            .zip(map.node(j).position)
            .map(|(&axis, &v)| (axis, json!(v)))
            .collect();
        let f = facts_of(facts, j);
        attrs.extend(f.frames.map(|n| ("frames", json!(n))));
        attrs.extend(f.label.as_ref().map(|l| ("label", json!(l))));
        attrs.extend(f.place.as_ref().map(|p| ("place", json!(p))));
        attrs.extend(f.place_probability.map(|p| ("place_probability", json!(p))));
        Attributes(attrs)
    }
}

/// networkx's node-link layout, its keys in networkx's order.
#[derive(Serialize)]
struct NodeLink {
    directed: bool,
    multigraph: bool,
    graph: GraphAttributes,
    nodes: Vec<NodeLinkNode>,
    edges: Vec<NodeLinkEdge>,
}

#[derive(Serialize)]
struct GraphAttributes {
    params: Params,
}

#[derive(Serialize)]
struct NodeLinkEdge {
    source: usize,
    target: usize,
    length: f64,
}

/// A node of the node-link layout: `id`, then its attributes, in that order.
struct NodeLinkNode(usize, Attributes);

impl Serialize for NodeLinkNode {
    fn serialize<S: serde::Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
        use serde::ser::SerializeMap;
        let mut map = s.serialize_map(Some(self.1 .0.len() + 1))?;
        map.serialize_entry("id", &self.0)?;
        for (k, v) in &self.1 .0 {
            map.serialize_entry(k, v)?;
        }
        map.end()
    }
}

/// The map in networkx's node-link layout (`networkx.node_link_graph(data)` reads it, networkx ≥ 3.6;
/// earlier versions with `edges="edges"`), one line.
pub fn write_node_link(map: &Map, facts: &[NodeFacts], out: &mut dyn Write) -> Result<()> {
    let nodes: Vec<NodeLinkNode> = (0..map.len())
        .map(|j| NodeLinkNode(j, Attributes::of(map, facts, j)))
        .collect();
    let edges = map
        .edges()
        .map(|(a, b)| NodeLinkEdge {
            source: a,
            target: b,
            length: length(map, a, b),
        })
        .collect();
    let data = NodeLink {
        directed: false,
        multigraph: false,
        graph: GraphAttributes {
            params: *map.params(),
        },
        nodes,
        edges,
    };
    serde_json::to_writer(&mut *out, &data)?;
    writeln!(out)?;
    Ok(())
}

/// `s` with every character XML 1.0 forbids (U+0000–U+0008, U+000B, U+000C, U+000E–U+001F, U+FFFE, U+FFFF)
/// replaced by U+FFFD, so that a label read from a file keeps a GraphML or SVG document well-formed (no XML
/// 1.0 escape can write them: `&#1;` is not well-formed either).
pub fn xml_chars(s: &str) -> std::borrow::Cow<'_, str> {
    let forbidden = |c: char| matches!(c, '\0'..='\u{8}' | '\u{b}' | '\u{c}' | '\u{e}'..='\u{1f}' | '\u{fffe}' | '\u{ffff}');
    if s.contains(forbidden) {
        s.replace(forbidden, "\u{fffd}").into()
    } else {
        s.into()
    }
}

/// Text with XML's five special characters escaped and the characters XML 1.0 forbids replaced
/// ([`xml_chars`]).
fn xml_escape(s: &str) -> String {
    xml_chars(s)
        .replace('&', "&amp;")
        .replace('<', "&lt;")
        .replace('>', "&gt;")
        .replace('"', "&quot;")
        .replace('\'', "&apos;")
}

/// The map as GraphML: node attributes `x`, `y`[, `z`] and the known facts, edge attribute `length`.
pub fn write_graphml(map: &Map, facts: &[NodeFacts], out: &mut dyn Write) -> Result<()> {
    let mut keys: Vec<(&str, &str)> = AXES[..map.position_dims()]
        .iter()
        .map(|&a| (a, "double"))
        .collect();
    keys.extend(fact_columns(facts).into_iter().map(|c| {
        let kind = match c {
            "frames" => "int",
            "place_probability" => "double",
            _ => "string",
        };
        (c, kind)
    }));
    let mut x = String::from(
        "<?xml version=\"1.0\" encoding=\"UTF-8\"?>\n\
         <graphml xmlns=\"http://graphml.graphdrawing.org/xmlns\" \
         xmlns:xsi=\"http://www.w3.org/2001/XMLSchema-instance\" \
         xsi:schemaLocation=\"http://graphml.graphdrawing.org/xmlns \
         http://graphml.graphdrawing.org/xmlns/1.0/graphml.xsd\">\n",
    );
    for (name, kind) in &keys {
        let _ = writeln!(
            x,
            "  <key id=\"{name}\" for=\"node\" attr.name=\"{name}\" attr.type=\"{kind}\"/>"
        );
    }
    x.push_str("  <key id=\"length\" for=\"edge\" attr.name=\"length\" attr.type=\"double\"/>\n");
    x.push_str("  <graph id=\"topomap\" edgedefault=\"undirected\">\n");
    for j in 0..map.len() {
        let _ = write!(x, "    <node id=\"{j}\">");
        for (name, value) in Attributes::of(map, facts, j).0 {
            let text = match value {
                Value::String(s) => xml_escape(&s),
                v => v.to_string(),
            };
            let _ = write!(x, "<data key=\"{name}\">{text}</data>");
        }
        x.push_str("</node>\n");
    }
    for (a, b) in map.edges() {
        let _ = writeln!(
            x,
            "    <edge source=\"{a}\" target=\"{b}\"><data key=\"length\">{}</data></edge>",
            length(map, a, b)
        );
    }
    x.push_str("  </graph>\n</graphml>\n");
    out.write_all(x.as_bytes())?;
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Nodes at (0, 0), (3, 4) and (3, 5): λ = 0.9 makes each a new node; the walk 0 → 1 → 2 → 0 links
    /// 0–1 (length 5), 1–2 (length 1) and, on the way back, 0–2.
    fn map() -> Map {
        let mut map = Map::new(Params::default(), 2, 1).unwrap();
        for p in [[0.0, 0.0], [3.0, 4.0], [3.0, 5.0], [0.0, 0.0]] {
            map.step(&p, &[1.0]).unwrap();
        }
        map
    }

    fn facts() -> Vec<NodeFacts> {
        (0..3)
            .map(|j| NodeFacts {
                frames: Some(j + 1),
                label: Some(if j == 0 { "a<&>" } else { "b" }.to_string()),
                ..NodeFacts::default()
            })
            .collect()
    }

    fn text(write: impl Fn(&mut dyn Write) -> Result<()>) -> String {
        let mut out = Vec::new();
        write(&mut out).unwrap();
        String::from_utf8(out).unwrap()
    }

    #[test]
    fn edges_csv_has_each_edge_once_with_its_length() {
        let csv = text(|out| write_edges_csv(&map(), out));
        assert_eq!(
            csv,
            "source,target,length\n0,1,5\n0,2,5.830951894845301\n1,2,1\n"
        );
    }

    #[test]
    fn node_csv_and_json_carry_the_known_facts_only() {
        let csv = text(|out| write_csv(&map(), &facts(), &[], out));
        assert_eq!(
            csv.lines().next().unwrap(),
            "node,x,y,frames,label,c_0,delta_0"
        );
        assert_eq!(csv.lines().nth(1).unwrap(), "0,0,0,1,a<&>,1,0");
        let json: Value = serde_json::from_str(&text(|out| write_json(&map(), &[], out))).unwrap();
        assert_eq!(json["nodes"][1]["node"], 1);
        assert_eq!(json["nodes"][1]["position"], json!([3.0, 4.0]));
        assert!(json["nodes"][1].get("frames").is_none());
        assert_eq!(json["edges"], json!([[0, 1], [0, 2], [1, 2]]));
    }

    #[test]
    fn graphml_and_node_link_hold_the_same_graph() {
        let xml = text(|out| write_graphml(&map(), &facts(), out));
        assert!(xml
            .contains("<key id=\"frames\" for=\"node\" attr.name=\"frames\" attr.type=\"int\"/>"));
        assert!(xml.contains(
            "<node id=\"0\"><data key=\"x\">0.0</data><data key=\"y\">0.0</data><data key=\"frames\">1</data><data key=\"label\">a&lt;&amp;&gt;</data></node>"
        ));
        assert!(
            xml.contains("<edge source=\"1\" target=\"2\"><data key=\"length\">1</data></edge>")
        );
        let data: Value =
            serde_json::from_str(&text(|out| write_node_link(&map(), &facts(), out))).unwrap();
        assert_eq!(data["directed"], false);
        assert_eq!(
            data["nodes"][2],
            json!({"id": 2, "x": 3.0, "y": 5.0, "frames": 3, "label": "b"})
        );
        assert_eq!(
            data["edges"][0],
            json!({"source": 0, "target": 1, "length": 5.0})
        );
        assert_eq!(data["graph"]["params"]["lambda"], 0.9);
    }

    #[test]
    fn csv_text_cells_that_a_spreadsheet_would_run_start_with_a_quote() {
        let labels = [
            "=cmd|' /C calc'!A0",
            "+SUM(1)",
            "-2+3",
            "@SUM(1+1)",
            "\tx",
            "\rx",
            "a=b",
            "b",
        ];
        let facts: Vec<NodeFacts> = (0..3)
            .map(|j| NodeFacts {
                label: Some(labels[j].to_string()),
                place: Some(labels[j + 3].to_string()),
                ..NodeFacts::default()
            })
            .collect();
        let csv = text(|out| write_csv(&map(), &facts, &[], out));
        let mut reader = csv::Reader::from_reader(csv.as_bytes());
        let cells: Vec<Vec<String>> = reader
            .records()
            .map(|r| r.unwrap().iter().map(str::to_string).collect())
            .collect();
        // node, x, y, label, place, c_0, delta_0.
        assert_eq!(cells[0][3..5], ["'=cmd|' /C calc'!A0", "'@SUM(1+1)"]);
        assert_eq!(cells[1][3..5], ["'+SUM(1)", "'\tx"]);
        assert_eq!(cells[2][3..5], ["'-2+3", "'\rx"]);
        assert_eq!(csv_text("a=b"), "a=b");
        // Numbers stay numbers, negative ones too.
        let mut map = Map::new(Params::default(), 2, 1).unwrap();
        map.step(&[-1.5, -2.0], &[-3.0]).unwrap();
        let csv = text(|out| write_csv(&map, &[], &[], out));
        assert_eq!(csv.lines().nth(1).unwrap(), "0,-1.5,-2,-3,0");
    }

    #[test]
    fn graphml_replaces_the_characters_xml_forbids() {
        assert_eq!(
            xml_chars("a\u{1}b\u{b}\u{fffe}\tc\n"),
            "a\u{fffd}b\u{fffd}\u{fffd}\tc\n"
        );
        assert!(matches!(xml_chars("plain"), std::borrow::Cow::Borrowed(_)));
        let facts = vec![NodeFacts {
            label: Some("bad\u{1}\u{0}label".to_string()),
            ..NodeFacts::default()
        }];
        let xml = text(|out| write_graphml(&map(), &facts, out));
        assert!(
            xml.contains("<data key=\"label\">bad\u{fffd}\u{fffd}label</data>"),
            "{xml}"
        );
        assert!(!xml.contains(['\u{0}', '\u{1}']));
    }
}
