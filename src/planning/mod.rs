//! Viewpoint-aware belief space planning (DESIGN §4). Pure.
