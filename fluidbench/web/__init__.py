"""The pipeline in a web page: any browser with WebGL2 (a phone on the same network) replays
what the native pipeline issues and posts its timings into the same results CSVs."""
