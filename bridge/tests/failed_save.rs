//! A recording that cannot be saved is named in `completed` (`recording_error`), not only an
//! empty `recording_id`; the run itself goes on.

mod common;

use common::*;
use serde_json::json;

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_failed_save_is_named_in_completed() {
    let lab = lab().await;
    // The recordings folder goes away under the running bridge.
    std::fs::remove_dir_all(lab.dir.path().join("recordings")).unwrap();
    let mut c = controller(lab.bridge.addr).await;
    upload(&mut c, "p", &climb(30, 0.01, 0.2)).await;
    send(&mut c, json!({"v":1,"type":"execute","plan_id":"p","start":"current"})).await;
    let done = completed_after(&mut c, 29).await;
    assert_eq!(
        (done["steps"].clone(), done["aborted"].clone()),
        (json!(30), json!(false)),
        "{done}"
    );
    assert_eq!(done["recording_id"], "", "{done}");
    let why = done["recording_error"].as_str().unwrap_or_default();
    assert!(why.contains("recordings") && why.contains("No such file"), "{done}");
    lab.bridge.shutdown().await;
}
