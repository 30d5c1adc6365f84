-- robopt's PostgreSQL schema, version 1: the same records as the sled store, as versioned
-- protobuf in bytea columns, with the columns the queries filter and order on beside them.

-- Names sort bytewise (COLLATE "C"), as sled's keys do, so ListStudies pages the same way on
-- every backend and every server locale.
CREATE TABLE studies (
    name     TEXT COLLATE "C" PRIMARY KEY,
    id       BIGINT NOT NULL UNIQUE,
    -- The compare-and-set column: every commit of the study names the revision it read.
    revision BIGINT NOT NULL,
    record   BYTEA NOT NULL
);

-- Study ids are never reused, so rows of a deleted study can never be mistaken for a new
-- study of the same name.
CREATE SEQUENCE study_ids START 1;

CREATE TABLE trials (
    study_id BIGINT NOT NULL REFERENCES studies (id) ON DELETE CASCADE,
    trial_id BIGINT NOT NULL,
    -- Whether the stored state is PENDING: Suggest's expiry and affinity read those few.
    pending  BOOLEAN NOT NULL,
    record   BYTEA NOT NULL,
    PRIMARY KEY (study_id, trial_id)
);
CREATE INDEX trials_pending ON trials (study_id, trial_id) WHERE pending;

-- One recommendation snapshot per model fit: derived data.
CREATE TABLE recommendations (
    study_id     BIGINT NOT NULL REFERENCES studies (id) ON DELETE CASCADE,
    data_version BIGINT NOT NULL,
    snapshot     BYTEA NOT NULL,
    PRIMARY KEY (study_id, data_version)
);

-- The health check's write: one row, upserted by every replica's probe.
CREATE TABLE health_probe (
    id INTEGER PRIMARY KEY,
    at TIMESTAMPTZ NOT NULL
);
