"""Training pi* and pi1 concurrently (paper §4.1-4.2, Algorithm 1, appendix A.1-A.2)."""
