//! The training of the shipped models in view: each model's validation scores (the
//! `<model>.eval.csv` that `scr train` and `scr eval-model` write beside the model) in one
//! table, and its loss curves (`<model>.loss.png`). Plain Rust, tested natively; the page's
//! section is `ui/training.rs`.

/// One model's validation scores, as `scr eval-model` writes them.
#[derive(Clone, Debug, PartialEq)]
pub struct EvalRow {
    /// The model.
    pub model: String,
    /// Image MSE of 0.5 s rollouts from validation frames.
    pub mse_half_s: f64,
    /// The same over 1 s.
    pub mse_1s: f64,
    /// Reconstruction MSE (encode, decode).
    pub reconstruction: f64,
    /// Latent drift over a 10 s hold at the recorded static pressures, latent stds.
    pub hold_drift: f64,
    /// The latent std the planner divides by.
    pub latent_std: f64,
}

/// Reads an `eval.csv` (a header, then one row per model): the first row, or what is wrong,
/// naming the column.
pub fn parse_eval_csv(text: &str) -> Result<EvalRow, String> {
    let mut lines = text.lines().filter(|l| !l.trim().is_empty());
    let header: Vec<&str> = lines.next().ok_or("an empty file")?.split(',').map(str::trim).collect();
    let row: Vec<&str> = lines
        .next()
        .ok_or("a header without a row")?
        .split(',')
        .map(str::trim)
        .collect();
    let cell = |name: &str| -> Result<&str, String> {
        let i = header
            .iter()
            .position(|h| *h == name)
            .ok_or_else(|| format!("no column `{name}`"))?;
        row.get(i)
            .copied()
            .ok_or_else(|| format!("column `{name}` has no value"))
    };
    let number = |name: &str| -> Result<f64, String> {
        let v = cell(name)?;
        v.parse::<f64>()
            .map_err(|_| format!("column `{name}` holds `{v}`, not a number"))
    };
    Ok(EvalRow {
        model: cell("model")?.to_owned(),
        mse_half_s: number("mse_0.5s")?,
        mse_1s: number("mse_1s")?,
        reconstruction: number("reconstruction")?,
        hold_drift: number("hold_latent_drift")?,
        latent_std: number("latent_std")?,
    })
}

/// The table's header and one row per model, formatted (units in the header).
pub fn table(rows: &[EvalRow]) -> (Vec<&'static str>, Vec<Vec<String>>) {
    let header = vec![
        "model",
        "image MSE, 0.5 s",
        "image MSE, 1 s",
        "reconstruction MSE",
        "hold drift, latent stds",
        "latent std",
    ];
    let body = rows
        .iter()
        .map(|r| {
            vec![
                r.model.clone(),
                format!("{:.2e}", r.mse_half_s),
                format!("{:.2e}", r.mse_1s),
                format!("{:.2e}", r.reconstruction),
                format!("{:.2}", r.hold_drift),
                format!("{:.3}", r.latent_std),
            ]
        })
        .collect();
    (header, body)
}

/// Where a shipped model's files beside it are, next to the page: its validation scores and
/// its loss curves (`None` for the authors' converted checkpoints, which have none).
pub fn files_of(name: &str) -> Option<(String, String)> {
    (!crate::shipped::REAL.contains(&name))
        .then(|| (format!("models/{name}.eval.csv"), format!("models/{name}.loss.png")))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn an_eval_csv_reads_by_column_name_and_a_bad_one_is_named() {
        let text = "model,windows,mse_0.5s,mse_1s,reconstruction,hold_states,hold_latent_drift,hold_image_mse,hold_image_mse_start,latent_std\n\
                    von,50,2.08e-3,2.07e-3,1.62e-3,49,1.37e-1,2.0e-3,1.66e-3,8.58e-2\n";
        let r = parse_eval_csv(text).unwrap();
        assert_eq!(r.model, "von");
        assert_eq!(
            (r.mse_half_s, r.mse_1s, r.hold_drift, r.latent_std),
            (2.08e-3, 2.07e-3, 0.137, 0.0858)
        );
        let (header, body) = table(&[r]);
        assert_eq!(header.len(), body[0].len());
        assert_eq!(body[0][1], "2.08e-3");
        assert!(parse_eval_csv("").unwrap_err().contains("empty"));
        assert!(
            parse_eval_csv("model,mse_0.5s\nvon,x\n")
                .unwrap_err()
                .contains("`mse_0.5s` holds `x`")
        );
        assert!(
            parse_eval_csv("model\nvon\n")
                .unwrap_err()
                .contains("no column `mse_0.5s`")
        );
    }

    #[test]
    fn the_shipped_models_have_their_files_and_the_authors_checkpoints_none() {
        assert_eq!(
            files_of("von"),
            Some(("models/von.eval.csv".into(), "models/von.loss.png".into()))
        );
        assert_eq!(files_of("ral_koopman"), None);
        // Every shipped model has both files in static/models.
        let dir = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../static");
        for name in crate::shipped::SHIPPED {
            let (csv, png) = files_of(name).unwrap();
            let text = std::fs::read_to_string(dir.join(&csv)).unwrap();
            assert_eq!(parse_eval_csv(&text).unwrap().model, *name, "{csv}");
            assert!(dir.join(&png).exists(), "{png}");
        }
    }
}
