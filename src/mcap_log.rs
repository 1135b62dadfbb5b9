//! MCAP recording and reading of the daemon's channels (`feed`): issue 21, item 2.
