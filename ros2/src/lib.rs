//! topomap's ROS 2 transport: a DDS participant and ROS 2 node in pure Rust (ros2-client and RustDDS, no ROS
//! installation, no C library) that subscribes to topics and hands on each message as the CDR bytes a ROS 2 bag
//! stores, so that the readers of recordings decode live messages too; and the encoders of what the live node
//! publishes (`std_msgs/msg/String`, `geometry_msgs/msg/PoseStamped`, `visualization_msgs/msg/MarkerArray`).
//!
//! ```no_run
//! use std::time::Duration;
//! use topomap_ros2::{msgs, Participant, Qos};
//!
//! let participant = Participant::new(0, "topomap")?;
//! let mut images = participant.subscribe("/camera/image_raw/compressed", "sensor_msgs/msg/CompressedImage", Qos::SensorData)?;
//! let status = participant.publisher("/topomap/status", "std_msgs/msg/String", Qos::Reliable)?;
//! while let Some(message) = images.recv_timeout(Duration::from_secs(5)) {
//!     let message = message?;
//!     status.publish(&msgs::string(&format!("{} bytes on {}", message.data.len(), message.topic)))?;
//! }
//! # Ok::<(), topomap_ros2::Ros2Error>(())
//! ```
#![deny(missing_docs)]

/// Little-endian CDR writing.
mod cdr;
/// The crate's error type.
mod error;
/// Encoders of the messages the live node publishes, with their `.msg` layouts.
pub mod msgs;
/// ROS 2 topic and type names as DDS spells them.
pub mod names;
/// The participant, its subscriptions and publishers.
mod participant;
/// The QoS profiles of ROS 2 drivers.
mod qos;

pub use error::Ros2Error;
pub use participant::{Participant, Publisher, RawMessage, Subscription, TopicInfo};
pub use qos::Qos;

#[cfg(test)]
mod tests {
    /// A live node reads each topic on a thread of its own and shares the participant between them.
    #[test]
    fn handles_cross_threads() {
        fn send<T: Send>() {}
        fn sync<T: Sync>() {}
        send::<crate::Participant>();
        sync::<crate::Participant>();
        send::<crate::Subscription>();
        send::<crate::Publisher>();
        sync::<crate::Publisher>();
    }
}
