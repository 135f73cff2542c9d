"""The PPO stepping-stone baseline (issue 24): ``env`` (the environment), ``train`` (resumable
PPO), ``evaluate`` (records rows on the sweep's terrains). Needs the ``rl`` extra (brax)."""
