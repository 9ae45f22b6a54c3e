"""The control law: the model, the inner loop (eq. 14, 24), learning (eq. 30 and better), references, metrics; pure."""
