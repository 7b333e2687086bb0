//! The participant's refusals (bad domain, names, types, headers), and two participants of this process talking
//! to each other, RustDDS to RustDDS, on this machine's own network.

use std::time::{Duration, Instant};

use topomap_ros2::{msgs, Participant, Qos, Ros2Error};

#[test]
fn bad_settings_are_refused_with_what_was_wrong() {
    let err = Participant::new(233, "topomap").err().unwrap();
    assert!(matches!(err, Ros2Error::DomainId(233)), "{err}");
    assert_eq!(
        err.to_string(),
        "ROS domain id 233 is out of range: it must be 0 to 232"
    );
    let err = Participant::new(0, "2topomap").err().unwrap();
    assert!(matches!(err, Ros2Error::Name { kind: "node", .. }), "{err}");

    let participant = Participant::new(17, "topomap_refusals").unwrap();
    assert_eq!(participant.domain_id(), 17);
    let err = participant
        .subscribe("/camera image", "sensor_msgs/msg/Image", Qos::SensorData)
        .err()
        .unwrap();
    assert!(err.to_string().contains("\"/camera image\""), "{err}");
    let err = participant
        .subscribe("/camera", "sensor_msgs/Image", Qos::SensorData)
        .err()
        .unwrap();
    assert!(matches!(err, Ros2Error::MessageType(_)), "{err}");

    let status = participant
        .publisher("~/status", "std_msgs/msg/String", Qos::Reliable)
        .unwrap();
    assert_eq!(status.topic(), "/topomap_refusals/status");
    for bad in [
        &[][..],
        &[0, 1],
        &[0, 0, 0, 0, 1, 0, 0, 0, 0],
        &[0, 1, 0, 2, 1, 0, 0, 0, 0],
    ] {
        let err = status.publish(bad).unwrap_err();
        assert!(
            matches!(err, Ros2Error::Encapsulation { .. }),
            "{bad:?}: {err}"
        );
        assert!(
            err.to_string().contains("/topomap_refusals/status"),
            "{err}"
        );
    }
    status.publish(&msgs::string("ok")).unwrap();
}

#[test]
fn two_participants_of_one_process_exchange_messages() {
    let started = Instant::now();
    let a = Participant::new(42, "topomap_a").unwrap();
    let b = Participant::new(42, "topomap_b").unwrap();
    let publisher = a
        .publisher("/chatter", "std_msgs/msg/String", Qos::Reliable)
        .unwrap();
    let mut subscription = b
        .subscribe("chatter", "std_msgs/msg/String", Qos::Reliable)
        .unwrap();
    let deadline = Instant::now() + Duration::from_secs(10);
    while publisher.subscriptions() == 0 && Instant::now() < deadline {
        std::thread::sleep(Duration::from_millis(20));
    }
    assert_eq!(
        publisher.subscriptions(),
        1,
        "the subscription never matched"
    );
    let sent: Vec<Vec<u8>> = (0..5)
        .map(|i| msgs::string(&format!("message {i}")))
        .collect();
    for m in &sent {
        publisher.publish(m).unwrap();
    }
    for want in &sent {
        let got = subscription
            .recv_timeout(Duration::from_secs(5))
            .expect("a message")
            .unwrap();
        // The writer pads the payload with zeros to a multiple of 4 bytes: 4 + 4 + 10 = 18 bytes arrive as 20.
        assert_eq!(got.data.len(), 20);
        assert_eq!(&got.data[..18], &want[..]);
        assert_eq!(got.data[18..], [0, 0]);
        assert_eq!(got.topic, "/chatter");
        assert_eq!(got.ros_type, "std_msgs/msg/String");
    }
    assert!(
        subscription
            .recv_timeout(Duration::from_millis(200))
            .is_none(),
        "only five were sent"
    );
    let topics = b.topics();
    assert!(
        topics
            .iter()
            .any(|t| t.topic == "/chatter" && t.ros_type == "std_msgs/msg/String"),
        "{topics:?}"
    );
    // Its own writers are not among what a participant discovers.
    assert!(!a.topics().iter().any(|t| t.topic == "/chatter"));
    println!(
        "matched and exchanged in {:.2} s",
        started.elapsed().as_secs_f64()
    );
}

/// A sensor-data reader keeps the newest 5 messages until they are taken, in order: a slow consumer finds the
/// latest frames. RustDDS trims its history lazily, so a few older ones may still precede them (up to three of
/// the seven seen here): a consumer that wants only the newest drains with `recv_timeout(Duration::ZERO)`, which
/// takes without waiting.
#[test]
fn a_sensor_data_reader_keeps_the_newest_five() {
    let a = Participant::new(43, "topomap_camera").unwrap();
    let b = Participant::new(43, "topomap_slow").unwrap();
    let publisher = a
        .publisher("/frames", "std_msgs/msg/String", Qos::SensorData)
        .unwrap();
    let mut subscription = b
        .subscribe("/frames", "std_msgs/msg/String", Qos::SensorData)
        .unwrap();
    let deadline = Instant::now() + Duration::from_secs(10);
    while publisher.subscriptions() == 0 && Instant::now() < deadline {
        std::thread::sleep(Duration::from_millis(20));
    }
    // Both sides must know each other before best-effort data flows.
    std::thread::sleep(Duration::from_millis(300));
    let mut burst = |from: usize| {
        for i in from..from + 12 {
            publisher
                .publish(&msgs::string(&format!("frame {i:02}")))
                .unwrap();
        }
        std::thread::sleep(Duration::from_millis(500));
        let mut got = Vec::new();
        while let Some(m) = subscription.recv_timeout(Duration::ZERO) {
            got.push(String::from_utf8_lossy(&m.unwrap().data[8..16]).into_owned());
        }
        got
    };
    for from in [0, 12, 24] {
        let got = burst(from);
        let newest: Vec<String> = (from + 7..from + 12)
            .map(|i| format!("frame {i:02}"))
            .collect();
        assert!(got.ends_with(&newest), "burst from {from}: {got:?}");
        assert!(
            got.windows(2).all(|w| w[0] < w[1]),
            "burst from {from}: out of order: {got:?}"
        );
        assert!(
            got[0] >= format!("frame {from:02}"),
            "burst from {from}: an earlier burst's frame: {got:?}"
        );
    }
}
