-- Where each study's newest model fit ended (its hyperparameter samples, a
-- StoredWarmStart message): derived data. A replica's first fit of a study, or
-- any fit after a restart, starts its chain there instead of from the prior.
CREATE TABLE warm_starts (
    study_id     BIGINT PRIMARY KEY REFERENCES studies (id) ON DELETE CASCADE,
    data_version BIGINT NOT NULL,
    state        BYTEA NOT NULL
);
