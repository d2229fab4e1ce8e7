"""The surrogate as an MLflow pyfunc model, logged *from code* (this file), so loading it never unpickles.

MLflow executes this file to build the model and hands it the logged artifact ``surrogate`` (a directory
saved by ``Surrogate.save``). Input: a DataFrame of PhantomParams fields plus ``indentation_mm``; output: the
prediction's columns.
"""

from __future__ import annotations

import mlflow
import pandas as pd
from mlflow.pyfunc import PythonModel

from fem.params import PhantomParams

OUTPUT_COLUMNS = ("motion_mm", "motion_lo_mm", "motion_hi_mm", "u_mm", "v_mm", "w_mm", "force_n", "extrapolating")


def example_input(n: int = 2) -> pd.DataFrame:
    rows = [PhantomParams().to_dict() | {"indentation_mm": 6.0 * (k + 1) / n} for k in range(n)]
    return pd.DataFrame(rows).drop(columns=["schema_version"])


class SurrogatePyfunc(PythonModel):
    def load_context(self, context) -> None:  # noqa: ANN001
        from surrogate.model import Surrogate

        self.model = Surrogate.load(context.artifacts["surrogate"])

    def predict(self, context, model_input: pd.DataFrame, params=None) -> pd.DataFrame:  # noqa: ANN001
        p = self.model.predict_columns({c: model_input[c].to_numpy() for c in model_input.columns})
        return pd.DataFrame({c: getattr(p, c) for c in OUTPUT_COLUMNS})


mlflow.models.set_model(SurrogatePyfunc())
