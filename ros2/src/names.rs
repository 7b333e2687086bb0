//! ROS 2 names as DDS spells them (the ROS 2 design article "Topic and Service name mapping to DDS"):
//!
//! ```text
//! topic   /camera/image_raw      <->  rt/camera/image_raw
//! type    sensor_msgs/msg/Image  <->  sensor_msgs::msg::dds_::Image_
//! ```
//!
//! The node sits in the root namespace, so a relative topic name `camera/image_raw` is `/camera/image_raw` and a
//! private one `~/markers` is `/<node>/markers`.

use crate::Ros2Error;

/// The DDS topic prefix of ROS 2 topics ("ROS topic"); services use `rq/` and `rr/`.
const TOPIC_PREFIX: &str = "rt";

/// Checks a node's base name: letters, digits and underscores, not starting with a digit.
pub fn check_node_name(name: &str) -> Result<(), Ros2Error> {
    let bad = |why| {
        Err(Ros2Error::Name {
            kind: "node",
            name: name.to_string(),
            why,
        })
    };
    if name.is_empty() {
        return bad("it is empty");
    }
    if !name.chars().all(|c| c.is_ascii_alphanumeric() || c == '_') {
        return bad("only letters, digits and underscores are allowed");
    }
    if name.starts_with(|c: char| c.is_ascii_digit()) {
        return bad("it must not start with a digit");
    }
    Ok(())
}

/// The fully qualified form of a topic name as ROS 2 resolves it for node `node`: `/camera/image_raw` stays,
/// `camera/image_raw` becomes `/camera/image_raw`, `~/markers` becomes `/<node>/markers`.
pub fn resolve_topic(topic: &str, node: &str) -> Result<String, Ros2Error> {
    let bad = |why| {
        Err(Ros2Error::Name {
            kind: "topic",
            name: topic.to_string(),
            why,
        })
    };
    let full = if let Some(rest) = topic.strip_prefix("~/") {
        format!("/{node}/{rest}")
    } else if topic == "~" {
        format!("/{node}")
    } else if topic.starts_with('/') {
        topic.to_string()
    } else {
        format!("/{topic}")
    };
    if full == "/" {
        return bad("it is empty");
    }
    if full.ends_with('/') {
        return bad("it must not end with a slash");
    }
    if full.contains("//") {
        return bad("it must not contain repeated slashes");
    }
    if full.contains("__") {
        return bad("it must not contain repeated underscores");
    }
    if !full
        .chars()
        .all(|c| c.is_ascii_alphanumeric() || c == '_' || c == '/')
    {
        return bad("only letters, digits, underscores and slashes are allowed");
    }
    if full
        .split('/')
        .skip(1)
        .any(|token| token.starts_with(|c: char| c.is_ascii_digit()))
    {
        return bad("a name token must not start with a digit");
    }
    Ok(full)
}

/// The DDS topic of a fully qualified ROS topic: `/camera/image_raw` → `rt/camera/image_raw`.
pub fn dds_topic(ros_topic: &str) -> String {
    format!("{TOPIC_PREFIX}{ros_topic}")
}

/// The ROS topic of a DDS topic, if it is one (`rt/...`); services (`rq/`, `rr/`) and plain DDS topics are not.
pub fn ros_topic(dds_topic: &str) -> Option<String> {
    let rest = dds_topic.strip_prefix(TOPIC_PREFIX)?;
    (rest.starts_with('/') && rest.len() > 1).then(|| rest.to_string())
}

/// The DDS type of a ROS message type: `sensor_msgs/msg/Image` → `sensor_msgs::msg::dds_::Image_`.
pub fn dds_type(ros_type: &str) -> Result<String, Ros2Error> {
    let parts: Vec<&str> = ros_type.split('/').collect();
    let token = |s: &str| !s.is_empty() && s.chars().all(|c| c.is_ascii_alphanumeric() || c == '_');
    match parts[..] {
        [package, "msg", name] if token(package) && token(name) => {
            Ok(format!("{package}::msg::dds_::{name}_"))
        }
        _ => Err(Ros2Error::MessageType(ros_type.to_string())),
    }
}

/// The ROS message type of a DDS type, if it is one: `sensor_msgs::msg::dds_::Image_` → `sensor_msgs/msg/Image`.
pub fn ros_type(dds_type: &str) -> Option<String> {
    let parts: Vec<&str> = dds_type.split("::").collect();
    match parts[..] {
        [package, "msg", "dds_", name] => {
            let name = name.strip_suffix('_').filter(|n| !n.is_empty())?;
            (!package.is_empty()).then(|| format!("{package}/msg/{name}"))
        }
        _ => None,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn topics_map_to_rt_and_back() {
        assert_eq!(dds_topic("/camera/image_raw"), "rt/camera/image_raw");
        assert_eq!(
            ros_topic("rt/camera/image_raw").as_deref(),
            Some("/camera/image_raw")
        );
        assert_eq!(ros_topic("rt/tf_static").as_deref(), Some("/tf_static"));
        // Services and DDS's own topics are not ROS topics.
        assert_eq!(ros_topic("rq/topomap/get_parametersRequest"), None);
        assert_eq!(ros_topic("ros_discovery_info"), None);
        assert_eq!(ros_topic("rt/"), None);
    }

    #[test]
    fn types_map_to_dds_and_back() {
        assert_eq!(
            dds_type("sensor_msgs/msg/Image").unwrap(),
            "sensor_msgs::msg::dds_::Image_"
        );
        assert_eq!(
            dds_type("visualization_msgs/msg/MarkerArray").unwrap(),
            "visualization_msgs::msg::dds_::MarkerArray_"
        );
        assert_eq!(
            ros_type("tf2_msgs::msg::dds_::TFMessage_").as_deref(),
            Some("tf2_msgs/msg/TFMessage")
        );
        assert_eq!(
            ros_type("rmw_dds_common::msg::dds_::ParticipantEntitiesInfo_").as_deref(),
            Some("rmw_dds_common/msg/ParticipantEntitiesInfo")
        );
        assert_eq!(ros_type("ShapeType"), None);
        assert_eq!(ros_type("pkg::srv::dds_::Get_Request_"), None);
        for bad in [
            "sensor_msgs/Image",
            "sensor_msgs/srv/Image",
            "/msg/Image",
            "a/msg/B/c",
            "a b/msg/C",
        ] {
            assert!(
                matches!(dds_type(bad), Err(Ros2Error::MessageType(_))),
                "{bad}"
            );
        }
    }

    #[test]
    fn topic_names_resolve_as_ros_2_does() {
        assert_eq!(
            resolve_topic("/camera/image_raw", "topomap").unwrap(),
            "/camera/image_raw"
        );
        assert_eq!(resolve_topic("odom", "topomap").unwrap(), "/odom");
        assert_eq!(
            resolve_topic("~/markers", "topomap").unwrap(),
            "/topomap/markers"
        );
        for bad in [
            "",
            "/",
            "/a/",
            "/a//b",
            "/a__b",
            "/a b",
            "/2d/image",
            "/camera/2",
        ] {
            let err = resolve_topic(bad, "topomap").unwrap_err();
            assert!(
                matches!(err, Ros2Error::Name { kind: "topic", .. }),
                "{bad}: {err}"
            );
        }
    }

    #[test]
    fn node_names_are_checked() {
        assert!(check_node_name("topomap").is_ok());
        assert!(check_node_name("topomap_2").is_ok());
        for bad in ["", "2topomap", "topo-map", "/topomap"] {
            assert!(check_node_name(bad).is_err(), "{bad}");
        }
    }
}
