"""Prints the shipped models' evaluation (static/models/*.eval.csv) as the README's markdown
table, next to the RA-L paper's real-robot multi-step MSE at 0.5 s. usage: model_table.py"""
import csv
import pathlib

PUBLISHED = {"koopman_abcd": "0.98", "koopman": "5.66", "von": "6.56", "oscillator": "22.7"}
ORDER = ["koopman", "koopman_abcd", "mlp", "mlp_abcd", "oscillator", "von"]
root = pathlib.Path(__file__).resolve().parent.parent / "static" / "models"
print("| model | MSE 0.5 s (x1e-3) | MSE 1 s (x1e-3) | reconstruction (x1e-3) | hold: latent drift (std) | hold: image MSE (x1e-3) | latent std | RA-L real robot, 0.5 s (x1e-3) |")
print("|---|---|---|---|---|---|---|---|")
for m in ORDER:
    f = root / f"{m}.eval.csv"
    if not f.exists():
        print(f"| {m} | not trained yet | | | | | | {PUBLISHED.get(m, '-')} |")
        continue
    r = next(csv.DictReader(f.open()))
    k = lambda key: float(r[key]) * 1e3
    print(f"| {m} | {k('mse_0.5s'):.2f} | {k('mse_1s'):.2f} | {k('reconstruction'):.2f} | {float(r['hold_latent_drift']):.2f} | {k('hold_image_mse'):.2f} | {float(r['latent_std']):.4f} | {PUBLISHED.get(m, '-')} |")
