"""Configuration: the scenario file (`scenario`), its [mission] (`mission`), [mission.agent]
(`agent`) and the mission's bus key space (`keyspace`); the table checks are `protocols.tables`."""
