"""The handsplice HTTP service: FastAPI app, job records, blob storage, and the all-in-one runner."""
