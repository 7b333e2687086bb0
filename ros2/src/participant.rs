//! The DDS participant and ROS 2 node, and the raw-bytes readers and writers created on it.
//!
//! The node is ros2-client's, so that ROS 2 tools list it (`ros2 node list`; it announces itself in the graph
//! format of Iron and later, whose 16-byte ids Humble's tools do not read: there the topics work, the node's name
//! is not listed); its readers and writers are RustDDS's
//! own, made on the node's DDS participant with an adapter that hands the payload on unchanged instead of
//! deserializing it, so that no message type is declared here. RustDDS keeps the representation id of a
//! payload's encapsulation header but not its two option bytes, which RTPS says a receiver ignores: a received
//! message gets them as zero, as ROS 2 writers send them. Writers pad a payload with zeros to a multiple of 4
//! bytes (Cyclone DDS and RustDDS both do; XTypes has the options say how many), so a message may end with 0 to 3
//! zero bytes after its last field, which a CDR decoder reads past.

use std::collections::BTreeSet;
use std::sync::atomic::{AtomicI32, Ordering};
use std::sync::Mutex;
use std::time::{Duration, Instant, SystemTime, UNIX_EPOCH};

use ros2_client::{Context, ContextOptions, Node, NodeName, NodeOptions};
use rustdds::mio1::{Events, Interest, Poll, Token};
use rustdds::no_key::{self, DataWriter, SimpleDataReader};
use rustdds::{DataWriterStatus, RTPSEntity, RepresentationIdentifier, StatusEvented, TopicKind};

use crate::{names, Qos, Ros2Error};

/// The largest ROS domain id: RTPS's port of domain d, 7400 + 250·d (+ offsets), must fit in 16 bits.
const MAX_DOMAIN_ID: u16 = 232;

/// A topic some other participant publishes.
#[derive(Clone, Debug, PartialEq, Eq, PartialOrd, Ord)]
pub struct TopicInfo {
    /// The ROS topic name, `/camera/image_raw`.
    pub topic: String,
    /// The ROS message type, `sensor_msgs/msg/Image`.
    pub ros_type: String,
}

/// A message as it arrived.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct RawMessage {
    /// The ROS topic it came on.
    pub topic: String,
    /// Its ROS message type.
    pub ros_type: String,
    /// Its CDR serialization with the 4-byte encapsulation header, as a ROS 2 bag (.db3, .mcap) stores it; the
    /// writer may have padded it with up to 3 zero bytes to a multiple of 4.
    pub data: Vec<u8>,
    /// When it was taken from the reader: nanoseconds since the Unix epoch, on this machine's clock.
    pub received_ns: u64,
}

/// A serialized payload with its encapsulation header (representation id and two zero option bytes).
pub(crate) struct Payload(Vec<u8>);

/// The identity (de)serializer: a payload goes to and from DDS as bytes.
pub(crate) struct RawAdapter;

/// Little- and big-endian plain CDR (XCDR1), what ROS 2's writers send.
const ENCODINGS: [RepresentationIdentifier; 2] = [
    RepresentationIdentifier::CDR_LE,
    RepresentationIdentifier::CDR_BE,
];

impl no_key::DeserializerAdapter<Payload> for RawAdapter {
    type Error = std::convert::Infallible;
    type Decoded = Payload;

    fn supported_encodings() -> &'static [RepresentationIdentifier] {
        &ENCODINGS
    }

    fn transform_decoded(decoded: Payload) -> Payload {
        decoded
    }
}

impl no_key::DefaultDecoder<Payload> for RawAdapter {
    type Decoder = RawDecoder;
    const DECODER: RawDecoder = RawDecoder;
}

/// Puts the encapsulation header back in front of the payload RustDDS took it off.
#[derive(Clone)]
pub(crate) struct RawDecoder;

impl<'de> no_key::Decode<'de, Payload> for RawDecoder {
    type Error = std::convert::Infallible;

    fn decode_bytes(
        self,
        input: &'de [u8],
        encoding: RepresentationIdentifier,
    ) -> Result<Payload, Self::Error> {
        let mut data = Vec::with_capacity(4 + input.len());
        data.extend_from_slice(&encoding.to_bytes());
        data.extend_from_slice(&[0, 0]);
        data.extend_from_slice(input);
        Ok(Payload(data))
    }
}

impl no_key::SerializerAdapter<Payload> for RawAdapter {
    type Error = std::convert::Infallible;

    fn output_encoding() -> RepresentationIdentifier {
        RepresentationIdentifier::CDR_LE
    }

    /// The payload without its header, which RustDDS writes itself from [`Self::output_encoding`].
    fn to_bytes(value: &Payload) -> Result<rustdds::bytes::Bytes, Self::Error> {
        Ok(rustdds::bytes::Bytes::copy_from_slice(&value.0[4..]))
    }
}

/// One DDS domain participant with one ROS 2 node on it.
pub struct Participant {
    // Fields drop in this order: the node and the DDS entities before the context whose participant holds them.
    // Held for the node's lifetime: dropping it withdraws the node from the ROS graph.
    _node: Mutex<Node>,
    subscriber: rustdds::Subscriber,
    publisher: rustdds::Publisher,
    context: Context,
    node_name: String,
}

impl Participant {
    /// Joins DDS domain `domain_id` (the caller resolves `--domain-id` or `ROS_DOMAIN_ID`) as the ROS 2 node
    /// `/<node_name>`.
    pub fn new(domain_id: u16, node_name: &str) -> Result<Self, Ros2Error> {
        if domain_id > MAX_DOMAIN_ID {
            return Err(Ros2Error::DomainId(domain_id));
        }
        names::check_node_name(node_name)?;
        let create = |what| {
            move |e: &dyn std::fmt::Display| Ros2Error::Create {
                what,
                topic: node_name.to_string(),
                message: e.to_string(),
            }
        };
        let context = Context::with_options(ContextOptions::new().domain_id(domain_id))
            .map_err(|e| create("participant")(&e))?;
        let name = NodeName::new("/", node_name).map_err(|e| create("node")(&format!("{e:?}")))?;
        let node = context
            .new_node(name, NodeOptions::new().enable_rosout(false))
            .map_err(|e| create("node")(&format!("{e:?}")))?;
        let dp = context.domain_participant();
        let subscriber = dp
            .create_subscriber(&Qos::Reliable.policies())
            .map_err(|e| create("subscriber")(&e))?;
        let publisher = dp
            .create_publisher(&Qos::Reliable.policies())
            .map_err(|e| create("publisher")(&e))?;
        Ok(Participant {
            context,
            _node: Mutex::new(node),
            node_name: node_name.to_string(),
            subscriber,
            publisher,
        })
    }

    /// The DDS domain this participant is in.
    pub fn domain_id(&self) -> u16 {
        self.context.domain_id()
    }

    /// The topics other participants publish, as discovered so far (discovery takes a moment after
    /// [`Participant::new`]): ROS topics only, each with its ROS type, sorted.
    pub fn topics(&self) -> Vec<TopicInfo> {
        let dp = self.context.domain_participant();
        let own = dp.guid().prefix;
        let found: BTreeSet<TopicInfo> = dp
            .discovered_writers()
            .into_iter()
            .filter(|w| w.writer_proxy.remote_writer_guid.prefix != own)
            .filter_map(|w| {
                let data = w.publication_topic_data;
                Some(TopicInfo {
                    topic: names::ros_topic(&data.topic_name)?,
                    ros_type: names::ros_type(&data.type_name)?,
                })
            })
            .collect();
        found.into_iter().collect()
    }

    fn topic(
        &self,
        topic: &str,
        ros_type: &str,
        qos: Qos,
    ) -> Result<(String, rustdds::Topic), Ros2Error> {
        let ros_topic = names::resolve_topic(topic, &self.node_name)?;
        let dds_type = names::dds_type(ros_type)?;
        let t = self
            .context
            .domain_participant()
            .create_topic(
                names::dds_topic(&ros_topic),
                dds_type,
                &qos.policies(),
                TopicKind::NoKey,
            )
            .map_err(|e| Ros2Error::Create {
                what: "topic",
                topic: ros_topic.clone(),
                message: e.to_string(),
            })?;
        Ok((ros_topic, t))
    }

    /// Subscribes to `topic` (a ROS name: `/camera/image_raw`, `odom`, `~/x`) of message type `ros_type`
    /// (`sensor_msgs/msg/Image`). The reader's QoS must be no stronger than the publisher's (see [`Qos`]).
    pub fn subscribe(
        &self,
        topic: &str,
        ros_type: &str,
        qos: Qos,
    ) -> Result<Subscription, Ros2Error> {
        let (ros_topic, t) = self.topic(topic, ros_type, qos)?;
        let create = |what, e: &dyn std::fmt::Display| Ros2Error::Create {
            what,
            topic: ros_topic.clone(),
            message: e.to_string(),
        };
        let mut reader = self
            .subscriber
            .create_simple_datareader_no_key::<Payload, RawAdapter>(&t, Some(qos.policies()))
            .map_err(|e| create("reader", &e))?;
        let poll = Poll::new().map_err(|e| create("poll", &e))?;
        poll.registry()
            .register(&mut reader, Token(0), Interest::READABLE)
            .map_err(|e| create("poll", &e))?;
        Ok(Subscription {
            topic: ros_topic,
            ros_type: ros_type.to_string(),
            reader,
            poll,
            events: Events::with_capacity(4),
        })
    }

    /// A publisher of `ros_type` messages on `topic`.
    pub fn publisher(&self, topic: &str, ros_type: &str, qos: Qos) -> Result<Publisher, Ros2Error> {
        let (ros_topic, t) = self.topic(topic, ros_type, qos)?;
        let writer = self
            .publisher
            .create_datawriter_no_key::<Payload, RawAdapter>(&t, Some(qos.policies()))
            .map_err(|e| Ros2Error::Create {
                what: "writer",
                topic: ros_topic.clone(),
                message: e.to_string(),
            })?;
        Ok(Publisher {
            topic: ros_topic,
            writer,
            matched: AtomicI32::new(0),
        })
    }
}

/// The messages of one topic, in order of arrival.
pub struct Subscription {
    topic: String,
    ros_type: String,
    reader: SimpleDataReader<Payload, RawAdapter>,
    poll: Poll,
    events: Events,
}

impl Subscription {
    /// The fully qualified ROS topic.
    pub fn topic(&self) -> &str {
        &self.topic
    }

    /// The next message, waiting at most `timeout` for one (`Duration::ZERO`: not at all); `None` when none came.
    /// An error is one sample that could not be taken: the next call goes on with the next.
    pub fn recv_timeout(&mut self, timeout: Duration) -> Option<Result<RawMessage, Ros2Error>> {
        let deadline = Instant::now() + timeout;
        loop {
            // Notifications first, then the take: a sample arriving after the take wakes the poll below.
            self.reader.drain_read_notifications();
            match self.reader.try_take_one() {
                Ok(Some(change)) => {
                    let received_ns = SystemTime::now()
                        .duration_since(UNIX_EPOCH)
                        .map_or(0, |d| d.as_nanos() as u64);
                    let Payload(data) = change.into_value();
                    return Some(Ok(RawMessage {
                        topic: self.topic.clone(),
                        ros_type: self.ros_type.clone(),
                        data,
                        received_ns,
                    }));
                }
                Ok(None) => {}
                Err(e) => {
                    return Some(Err(Ros2Error::Read {
                        topic: self.topic.clone(),
                        message: e.to_string(),
                    }))
                }
            }
            let left = deadline.saturating_duration_since(Instant::now());
            if left.is_zero() {
                return None;
            }
            if let Err(e) = self.poll.poll(&mut self.events, Some(left)) {
                if e.kind() != std::io::ErrorKind::Interrupted {
                    return Some(Err(Ros2Error::Read {
                        topic: self.topic.clone(),
                        message: e.to_string(),
                    }));
                }
            }
        }
    }
}

/// A writer of one topic.
pub struct Publisher {
    topic: String,
    writer: DataWriter<Payload, RawAdapter>,
    /// The matched subscriptions, as the writer's last publication-matched status said.
    matched: AtomicI32,
}

impl Publisher {
    /// The fully qualified ROS topic.
    pub fn topic(&self) -> &str {
        &self.topic
    }

    /// How many subscriptions of other participants this publisher is matched with now.
    pub fn subscriptions(&self) -> usize {
        while let Some(status) = self.writer.try_recv_status() {
            if let DataWriterStatus::PublicationMatched { current, .. } = status {
                self.matched.store(current.count(), Ordering::Relaxed);
            }
        }
        usize::try_from(self.matched.load(Ordering::Relaxed)).unwrap_or(0)
    }

    /// Publishes one message: its little-endian CDR serialization with the encapsulation header `00 01 00 00`,
    /// as the encoders of [`crate::msgs`] write it.
    pub fn publish(&self, cdr: &[u8]) -> Result<(), Ros2Error> {
        if cdr.len() < 4
            || cdr[..2] != RepresentationIdentifier::CDR_LE.to_bytes()
            || cdr[2..4] != [0, 0]
        {
            return Err(Ros2Error::Encapsulation {
                topic: self.topic.clone(),
                header: cdr[..cdr.len().min(4)].to_vec(),
            });
        }
        self.writer
            .write(Payload(cdr.to_vec()), None)
            .map_err(|e| Ros2Error::Write {
                topic: self.topic.clone(),
                message: e.to_string(),
            })
    }

    /// Waits up to `within` until every matched reliable subscription has acknowledged every message published
    /// so far, so that a program about to exit does not take its last messages with it; whether they all were
    /// (true at once with best-effort QoS or no reliable subscription).
    pub fn delivered(&self, within: Duration) -> bool {
        self.writer
            .wait_for_acknowledgments(within)
            .unwrap_or(false)
    }
}
