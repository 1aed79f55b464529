"""The operator console: server-rendered pages over the same services as the API, signed in with an
operator key (a signed session cookie; forms carry a CSRF token)."""
