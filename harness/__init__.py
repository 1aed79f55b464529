"""What drives a running service, beside the science (``poleimage``) and the service (``app``): a local
server in a child process, robots uploading under load, faults (SIGKILLs), broken scan files, and the
end-to-end scoring of a simulated city. It may import both; neither imports it."""
