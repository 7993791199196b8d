//! The online smoother: `Smoother::update`, warm-started, staying at the batch optimum.
