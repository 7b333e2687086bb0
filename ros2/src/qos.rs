//! The three QoS profiles a ROS 2 node needs, as ROS 2's own presets define them (rmw's `qos_profiles.h`):
//!
//! ```text
//! SensorData  best effort, keep last 5,  volatile         rmw_qos_profile_sensor_data (camera drivers)
//! Reliable    reliable,    keep last 10, volatile         rmw_qos_profile_default (odometry, poses, markers)
//! Latched     reliable,    keep last 1,  transient local  what tf2 uses for /tf_static
//! ```
//!
//! A reader's QoS must be no stronger than the writer's: a best-effort reader matches every writer, a reliable
//! reader only reliable writers, and a transient-local reader only transient-local writers.

use rustdds::policy::{Durability, History, Reliability};
use rustdds::{QosPolicies, QosPolicyBuilder};

/// How long a reliable writer may block when its history is full (rmw's default for reliable writers).
const MAX_BLOCKING_TIME_MS: i64 = 100;

/// A QoS profile for a subscription or a publisher.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Qos {
    /// Best effort, keep last 5, volatile: ROS 2's sensor-data profile, what camera drivers publish with.
    SensorData,
    /// Reliable, keep last 10, volatile: ROS 2's default profile.
    Reliable,
    /// Reliable, transient local, keep last 1: a late subscriber still gets the last message (`/tf_static`).
    Latched,
}

impl Qos {
    /// The history depth: how many messages a reader keeps until they are taken, or a writer keeps to resend.
    pub fn depth(self) -> i32 {
        match self {
            Qos::SensorData => 5,
            Qos::Reliable => 10,
            Qos::Latched => 1,
        }
    }

    /// The DDS policies of the profile.
    pub(crate) fn policies(self) -> QosPolicies {
        let builder = QosPolicyBuilder::new().history(History::KeepLast {
            depth: self.depth(),
        });
        let reliable = Reliability::Reliable {
            max_blocking_time: rustdds::Duration::from_millis(MAX_BLOCKING_TIME_MS),
        };
        match self {
            Qos::SensorData => builder
                .reliability(Reliability::BestEffort)
                .durability(Durability::Volatile),
            Qos::Reliable => builder
                .reliability(reliable)
                .durability(Durability::Volatile),
            Qos::Latched => builder
                .reliability(reliable)
                .durability(Durability::TransientLocal),
        }
        .build()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn profiles_are_ros_2_presets() {
        let sensor = Qos::SensorData.policies();
        assert_eq!(sensor.reliability(), Some(Reliability::BestEffort));
        assert_eq!(sensor.durability(), Some(Durability::Volatile));
        assert_eq!(sensor.history(), Some(History::KeepLast { depth: 5 }));

        let reliable = Qos::Reliable.policies();
        assert!(reliable.is_reliable());
        assert_eq!(
            reliable.reliable_max_blocking_time(),
            Some(rustdds::Duration::from_millis(100))
        );
        assert_eq!(reliable.durability(), Some(Durability::Volatile));
        assert_eq!(reliable.history(), Some(History::KeepLast { depth: 10 }));

        let latched = Qos::Latched.policies();
        assert!(latched.is_reliable());
        assert_eq!(latched.durability(), Some(Durability::TransientLocal));
        assert_eq!(latched.history(), Some(History::KeepLast { depth: 1 }));
    }

    /// Which reader (requested) matches which writer (offered), by DDS's own compatibility check.
    #[test]
    fn readers_match_writers_as_dds_requires() {
        use Qos::*;
        let matches = |writer: Qos, reader: Qos| {
            writer
                .policies()
                .compliance_failure_wrt(&reader.policies())
                .is_none()
        };
        // A sensor-data reader takes any writer: a camera driver's best-effort one, a reliable one, a latched one.
        for writer in [SensorData, Reliable, Latched] {
            assert!(
                matches(writer, SensorData),
                "{writer:?} writer, sensor-data reader"
            );
        }
        // A reliable reader needs a reliable writer.
        assert!(!matches(SensorData, Reliable));
        assert!(matches(Reliable, Reliable));
        assert!(matches(Latched, Reliable));
        // A latched reader needs a transient-local writer: /tf_static's publishers are.
        assert!(!matches(SensorData, Latched));
        assert!(!matches(Reliable, Latched));
        assert!(matches(Latched, Latched));
    }
}
