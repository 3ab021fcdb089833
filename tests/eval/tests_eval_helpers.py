"""Constants shared by the evaluation tests and their conftest."""

TINY_MODEL = {"emb_dim": 16, "gru_hidden": 16, "mlp_hidden": 32}
TINY_WINDOW = 12
