"""hmhs around Gymnasium / highway-env (``pip install hmhs[gym]``); see docs/gymnasium.md."""
