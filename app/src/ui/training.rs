//! The training panel: the shipped models' validation scores in one table and their loss
//! curves, fetched from the files beside the models only when the panel is opened (a first
//! visit does not pay for them).

use leptos::prelude::*;

use super::Shared;
use crate::training::{EvalRow, files_of, parse_eval_csv, table};

/// Fetches every shipped model's `eval.csv`: the rows, and what could not be read.
async fn load_rows() -> (Vec<EvalRow>, Vec<String>) {
    let (mut rows, mut missing) = (Vec::new(), Vec::new());
    for name in crate::shipped::SHIPPED {
        let Some((csv, _)) = files_of(name) else { continue };
        match crate::fetch::bytes(&csv).await {
            Ok(b) => match parse_eval_csv(&String::from_utf8_lossy(&b)) {
                Ok(r) => rows.push(r),
                Err(e) => missing.push(format!("{csv}: {e}")),
            },
            Err(e) => missing.push(e),
        }
    }
    (rows, missing)
}

/// The panel.
pub fn section(sh: Shared) -> impl IntoView {
    let rows = RwSignal::new(None::<(Vec<EvalRow>, Vec<String>)>);
    let open = RwSignal::new(false);
    let toggle = move |ev: leptos::ev::Event| {
        use wasm_bindgen::JsCast;
        let now = ev
            .target()
            .and_then(|t| t.dyn_into::<web_sys::HtmlDetailsElement>().ok())
            .is_some_and(|d| d.open());
        open.set(now);
        if now && rows.with_untracked(Option::is_none) {
            leptos::task::spawn_local(async move { rows.set(Some(load_rows().await)) });
        }
    };
    let loaded_elsewhere = move || {
        sh.live.models.with(|ms| {
            ms.iter()
                .filter(|m| {
                    !crate::shipped::SHIPPED.contains(&m.name.as_str())
                        && !crate::shipped::REAL.contains(&m.name.as_str())
                })
                .map(|m| m.name.clone())
                .collect::<Vec<_>>()
        })
    };
    view! {
        <details class="panel" id="training" on:toggle=toggle>
            <summary><h2 class="inline">"Training"</h2>" the shipped models' validation scores and loss curves"</summary>
            <p class="help">"From the files scr train writes beside each model: multi-step image MSE of rollouts from validation frames, reconstruction, drift while held at a static pressure; the loss of every term per epoch. The authors' converted checkpoints have none."</p>
            <table id="training-table">
                {move || rows.get().map(|(r, _)| {
                    let (header, body) = table(&r);
                    view! {
                        <thead><tr>{header.into_iter().map(|h| view! { <th>{h}</th> }).collect_view()}</tr></thead>
                        <tbody>{body.into_iter().map(|row| view! { <tr>{row.into_iter().map(|c| view! { <td>{c}</td> }).collect_view()}</tr> }).collect_view()}</tbody>
                    }
                })}
            </table>
            <p class="error" id="training-missing">{move || rows.get().map(|(_, m)| if m.is_empty() { String::new() } else { format!("not shown: {}", m.join("; ")) }).unwrap_or_default()}</p>
            <p class="legend" id="training-loaded">{move || {
                let names = loaded_elsewhere();
                (!names.is_empty()).then(|| format!("{} loaded from a file: the page does not keep its training files; its loss curves and eval.csv are beside it where it was trained.", names.join(", ")))
            }}</p>
            <div class="losses">
                {move || open.get().then(|| crate::shipped::SHIPPED.iter().filter_map(|name| {
                    let (_, png) = files_of(name)?;
                    Some(view! { <figure><img src=png alt=format!("{name}: training loss per epoch") loading="lazy" /><figcaption>{name.to_string()}</figcaption></figure> })
                }).collect_view())}
            </div>
        </details>
    }
}
