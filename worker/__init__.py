"""RQ workers: they run the handsplice pipeline on queued jobs."""
