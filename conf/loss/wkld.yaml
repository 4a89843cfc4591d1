# weighted KL-divergence loss with a predicted log-variance (docs/method.md §14, §15)
name: wkld
