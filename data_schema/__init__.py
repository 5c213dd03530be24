"""The recording contract: JSON Schemas, the topic-role table and example documents."""
