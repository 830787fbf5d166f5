"""Configuration: the scenario file (`scenario`), its [mission] (`mission`), [mission.agent]
(`agent`), the mission's bus key space (`keyspace`), and a scenario checked for flight (`live`);
the table checks are `protocols.tables`."""
