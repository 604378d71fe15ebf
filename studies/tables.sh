# Shared by the study scripts (sourced): means of `scr evaluate control` CSVs and the pieces of
# their Markdown tables.

# mean_of CSV MODEL [TYPE]: the mean image MSE of MODEL's scored rows (of trajectory type
# TYPE), or "-" when the file or the rows are missing.
mean_of() {
  [ -f "$1" ] || { printf -- "-"; return; }
  awk -F, -v m="$2" -v t="${3:-}" 'FNR > 1 && $1 == m && $4 == "ok" && (t == "" || $2 == t) { s += $5; n++ } END { if (n) printf "%.3e", s / n; else printf "-" }' "$1"
}

# ratio A B: A / B to two decimals, or "-" when either is missing.
ratio() { awk -v a="$1" -v b="$2" 'BEGIN { if (a != "" && b != "" && a != "-" && b != "-") printf "%.2f", a / b; else printf "-" }'; }

# type_header TYPE...: the header and separator rows of a per-type table (twin, model, types).
type_header() {
  echo "| twin | model |$(printf ' %s |' "$@")"
  echo "|---|---|$(printf -- '---|%.0s' "$@")"
}

# compare CSV...: one line per (type, model) of the CSVs given: each file's mean image MSE,
# then each against the first.
compare() {
  awk -F, 'FNR == 1 { f++ } FNR > 1 && $4 == "ok" { k = $2 "," $1; s[f, k] += $5; n[f, k]++; keys[k] = 1 }
    END { for (k in keys) { split(k, a, ","); line = sprintf("%-22s %-13s", a[1], a[2]);
            for (i = 1; i <= f; i++) line = line sprintf(" %10.3e", s[i, k] / n[i, k]);
            for (i = 2; i <= f; i++) line = line sprintf(" %6.2f", s[i, k] / n[i, k] / (s[1, k] / n[1, k]));
            print line } }' "$@" | sort
}
