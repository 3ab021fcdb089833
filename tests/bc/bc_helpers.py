"""Constants shared by the behaviour-cloning tests."""

# a smaller network keeps the tests fast; the window (100) and chunk (20) stay the paper's
SMALL_MODEL = {"emb_dim": 32, "gru_hidden": 32, "mlp_hidden": 64}
