//! The I/O node protocol from outside the project: a node written in Python from docs/deployment.md's
//! description alone (`tests/python/io_node.py`, stock `eclipse-zenoh` and `struct`) drives the
//! real control loop and supervisor through a short session.

use bws_messages::command::Command;
use bws_messages::SessionState;
use bws_system_tests::rig::{system_on, Node};
use std::time::Duration;

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_python_node_written_from_the_docs_drives_a_session() {
    let script = concat!(env!("CARGO_MANIFEST_DIR"), "/python/io_node.py");
    let readme = std::fs::read_to_string(concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/../docs/deployment.md"
    ))
    .expect("docs/deployment.md");
    let text = std::fs::read_to_string(script).expect("script");
    // The frame layouts the script uses are the ones docs/deployment.md gives.
    for layout in ["\"<BBHIQififffIII\"", "\"<BBHIIIf\""] {
        assert!(text.contains(layout), "io_node.py no longer uses {layout}");
        assert!(
            readme.contains(layout),
            "docs/deployment.md must give the struct layout {layout}"
        );
    }
    let python = std::path::PathBuf::from(bws_system_tests::python());
    let sys = system_on(
        &[],
        Some(Node::Program(python, vec!["-u".into(), script.into()])),
    )
    .await;
    assert_eq!(sys.loop_.ready["hardware"], "io-node");
    sys.support(60.0).await;
    let at = sys.sample_count();
    sys.wait_samples(at, 1500).await;
    let t = sys.last_t() - 1.0;
    let mean = sys.mean_force_after(t);
    eprintln!("python node: mean force {mean:.2} N over the last second at 60 N");
    assert!((mean - 60.0).abs() < 2.0, "mean force {mean:.2} N at 60 N");
    let s = sys.samples_since(at);
    assert!(
        s.iter()
            .all(|x| x.flags & bws_messages::flags::DETECTED == 0),
        "a fault while the Python node ran: {:?}",
        s.iter()
            .map(|x| bws_messages::flags::names(x.flags))
            .find(|f| !f.is_empty())
    );
    let r = sys.cmd(Command::Stop {}).await;
    assert!(r.accepted, "{r:?}");
    sys.wait("idle after unloading", Duration::from_secs(30), |s| {
        s.state() == Some(SessionState::Idle)
    })
    .await;
    let readings = sys.readings.lock().expect("l").len();
    assert!(readings > 1000, "{readings} readings from the Python node");
}
