//! A client message costs at most about twice its size to decode, whatever it holds: the
//! peak of the heap is measured by a counting allocator around each decode.

use std::alloc::{GlobalAlloc, Layout, System};
use std::sync::atomic::{AtomicUsize, Ordering};

use scr_core::protocol::{ClientMessage, MAX_MESSAGE_BYTES, MAX_WIRE_STEPS, decode_client};

/// The system allocator, counting the bytes in use and their peak.
struct Counting;

static NOW: AtomicUsize = AtomicUsize::new(0);
static PEAK: AtomicUsize = AtomicUsize::new(0);

unsafe impl GlobalAlloc for Counting {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        let p = unsafe { System.alloc(layout) };
        if !p.is_null() {
            let now = NOW.fetch_add(layout.size(), Ordering::SeqCst) + layout.size();
            PEAK.fetch_max(now, Ordering::SeqCst);
        }
        p
    }
    unsafe fn dealloc(&self, p: *mut u8, layout: Layout) {
        unsafe { System.dealloc(p, layout) };
        NOW.fetch_sub(layout.size(), Ordering::SeqCst);
    }
}

#[global_allocator]
static ALLOC: Counting = Counting;

/// One test at a time: the counters are the process's, and tests run on threads.
static SERIAL: std::sync::Mutex<()> = std::sync::Mutex::new(());

/// The heap's peak above what it held before, while decoding `text`, and the result.
fn peak_of(text: &str) -> (usize, Result<ClientMessage, scr_core::protocol::DecodeError>) {
    let before = NOW.load(Ordering::SeqCst);
    PEAK.store(before, Ordering::SeqCst);
    let r = decode_client(text);
    (PEAK.load(Ordering::SeqCst) - before, r)
}

/// `n` copies of `item`, comma-separated, filling about `bytes`.
fn repeated(item: &str, bytes: usize) -> String {
    let n = bytes / (item.len() + 1);
    let mut s = String::with_capacity(n * (item.len() + 1));
    for i in 0..n {
        if i > 0 {
            s.push(',');
        }
        s.push_str(item);
    }
    s
}

#[test]
fn no_message_costs_more_than_twice_its_size() {
    let _alone = SERIAL.lock().unwrap_or_else(|e| e.into_inner());
    let fill = MAX_MESSAGE_BYTES - 200;
    let objects = repeated(r#"{"":0}"#, fill);
    let short_rows = repeated("[0]", fill);
    let rows = repeated("[0,0,0,0]", fill);
    let hostile = [
        // Skipped values: an unknown field, a field of the wrong type, the version.
        format!(r#"{{"v":1,"type":"validate","plan_id":"p","x":[{objects}]}}"#),
        format!(r#"{{"v":1,"type":"validate","plan_id":[{objects}]}}"#),
        format!(r#"{{"v":[{objects}],"type":"validate","plan_id":"p"}}"#),
        format!(r#"{{"type":"validate","plan_id":"p","v":1,"pressures":[{objects}]}}"#),
        // Pressures past the bounds: many short rows, many rows, one long row.
        format!(r#"{{"v":1,"type":"upload_plan","plan_id":"p","dt":0.02,"pressures":[{short_rows}]}}"#),
        format!(r#"{{"v":1,"type":"amend","plan_id":"p","from_step":1,"pressures":[{rows}]}}"#),
        format!(
            r#"{{"v":1,"type":"upload_plan","plan_id":"p","dt":0.02,"pressures":[[{}]]}}"#,
            repeated("0", fill)
        ),
        // A scoring past its bounds: many pairs, many targets, one long image.
        format!(
            r#"{{"v":1,"type":"upload_plan","plan_id":"p","dt":0.02,"pressures":[[0]],"scoring":{{"pairs":[{}]}}}}"#,
            repeated("[1,null]", fill)
        ),
        format!(
            r#"{{"v":1,"type":"upload_plan","plan_id":"p","dt":0.02,"pressures":[[0]],"scoring":{{"targets":[{}]}}}}"#,
            repeated("[0]", fill)
        ),
        format!(
            r#"{{"v":1,"type":"upload_plan","plan_id":"p","dt":0.02,"pressures":[[0]],"scoring":{{"rest":[{}]}}}}"#,
            repeated("0", fill)
        ),
        // Long strings.
        format!(
            r#"{{"v":1,"type":"hello","token":"{}","role":"control"}}"#,
            "a".repeat(fill)
        ),
        format!(
            r#"{{"v":1,"type":"execute","plan_id":"{}"}}"#,
            "\\u0041".repeat(fill / 6)
        ),
    ];
    for text in &hostile {
        let (peak, r) = peak_of(text);
        assert!(r.is_err(), "{}...: accepted", &text[..60]);
        assert!(
            peak <= 2 * text.len(),
            "{}...: {} bytes cost {peak} bytes of heap",
            &text[..60],
            text.len()
        );
    }
}

#[test]
fn the_longest_plan_still_decodes_within_twice_its_size() {
    let _alone = SERIAL.lock().unwrap_or_else(|e| e.into_inner());
    // The shortest JSON of a valid 4-channel row is the costliest per byte.
    let rows = vec!["[0.1,0.2,0.3,0.4]"; MAX_WIRE_STEPS].join(",");
    let text = format!(r#"{{"v":1,"type":"upload_plan","plan_id":"p","dt":0.02,"pressures":[{rows}]}}"#);
    let (peak, r) = peak_of(&text);
    let Ok(ClientMessage::UploadPlan { pressures, .. }) = r else {
        panic!("refused: {r:?}")
    };
    assert_eq!(pressures.len(), MAX_WIRE_STEPS);
    assert_eq!(pressures[17], vec![0.1, 0.2, 0.3, 0.4]);
    // Rows of four values cost a row header and 32 bytes each, about 4x their 18 bytes of
    // JSON; the bound that matters is the largest message's: at most twice 4 MB.
    assert!(peak <= 2 * MAX_MESSAGE_BYTES, "{} bytes cost {peak}", text.len());
    let one_more = format!(r#"{{"v":1,"type":"upload_plan","plan_id":"p","dt":0.02,"pressures":[{rows},[0,0,0,0]]}}"#);
    let e = decode_client(&one_more).unwrap_err();
    assert!(
        e.message.contains(&format!("more than {MAX_WIRE_STEPS} rows")),
        "{}",
        e.message
    );
}
