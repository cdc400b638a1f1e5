"""The job lifecycle, shared by the API (service/) and the workers (worker/): job records, the blob
store, the queue (enqueue, cancel, purge) and their settings. No HTTP here, and no core maths."""
