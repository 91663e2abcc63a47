"""Feature baselines (paper §3.2.2): kNN, SVM and Random Forest on the alpha-shape features.

They are retrained wherever they are needed (training takes seconds), so no model file is
shipped and nothing is ever unpickled.
"""

from __future__ import annotations

import numpy as np

__all__ = ["BASELINES", "fit_baselines", "predict_baseline"]

BASELINES = ("knn", "svm", "random_forest")
SVM_MAX_SAMPLES = 12_000  # the RBF SVM's fit grows ~quadratically in samples


def _make(name: str, seed: int):
    from sklearn.ensemble import RandomForestClassifier
    from sklearn.neighbors import KNeighborsClassifier
    from sklearn.pipeline import make_pipeline
    from sklearn.preprocessing import StandardScaler
    from sklearn.svm import SVC

    if name == "knn":
        return make_pipeline(StandardScaler(), KNeighborsClassifier(n_neighbors=7))
    if name == "svm":
        return make_pipeline(StandardScaler(), SVC(C=10.0, gamma="scale", random_state=seed))
    return RandomForestClassifier(n_estimators=200, min_samples_leaf=2, n_jobs=-1, random_state=seed)


def fit_baselines(features: np.ndarray, labels: np.ndarray, *, seed: int = 0, names=BASELINES) -> dict:
    """{name: fitted model} on features [S, F] (from `sample_features`) and labels [S]."""
    rng = np.random.default_rng(seed)
    features = np.nan_to_num(features.astype(np.float64))
    models = {}
    for name in names:
        x, y = features, labels
        if name == "svm" and len(y) > SVM_MAX_SAMPLES:
            pick = rng.choice(len(y), SVM_MAX_SAMPLES, replace=False)
            x, y = x[pick], y[pick]
        models[name] = _make(name, seed).fit(x, y)
    return models


def predict_baseline(model, features: np.ndarray) -> np.ndarray:
    """Predicted class index [S] (0 drone, 1 bird)."""
    return model.predict(np.nan_to_num(features.astype(np.float64)))
