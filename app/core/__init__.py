"""Settings, database and security shared by the service's domains."""
