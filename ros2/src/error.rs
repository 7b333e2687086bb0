use thiserror::Error;

/// What went wrong in the ROS 2 transport; every variant names the topic, type or setting concerned.
#[derive(Debug, Error)]
pub enum Ros2Error {
    /// A domain id outside 0..=232, the range whose RTPS ports fit in 16 bits.
    #[error("ROS domain id {0} is out of range: it must be 0 to 232")]
    DomainId(u16),
    /// A node or topic name that ROS 2's naming rules refuse.
    #[error("{kind} name {name:?} is not a valid ROS 2 name: {why}")]
    Name {
        /// "node" or "topic".
        kind: &'static str,
        /// The name as given.
        name: String,
        /// Which rule it breaks.
        why: &'static str,
    },
    /// A message type not written `package/msg/Type`.
    #[error("message type {0:?} is not a ROS 2 message type (expected package/msg/Type)")]
    MessageType(String),
    /// DDS refused to create the participant, node, topic, reader or writer.
    #[error("creating the DDS {what} for {topic:?}: {message}")]
    Create {
        /// The entity: "participant", "node", "topic", "reader", "writer".
        what: &'static str,
        /// The topic (or node) it was for.
        topic: String,
        /// DDS's own message.
        message: String,
    },
    /// A received sample that could not be taken from the reader.
    #[error("reading a message on {topic:?}: {message}")]
    Read {
        /// The ROS topic.
        topic: String,
        /// DDS's own message.
        message: String,
    },
    /// A message to publish without the little-endian CDR encapsulation header it must start with.
    #[error("message for {topic:?} is not little-endian CDR: its first 4 bytes are {header:02x?}, expected [00, 01, 00, 00]")]
    Encapsulation {
        /// The ROS topic.
        topic: String,
        /// The message's first bytes (at most four).
        header: Vec<u8>,
    },
    /// DDS failed to send a message.
    #[error("publishing on {topic:?}: {message}")]
    Write {
        /// The ROS topic.
        topic: String,
        /// DDS's own message.
        message: String,
    },
}
